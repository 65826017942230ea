"""Pure math on arrays: GMM/EM, GMR, SEDS, DS integration, coupled DS, metrics, model files.

Imports only numpy, scipy and the standard library; no plotting, printing or file I/O other
than model files (:mod:`dynamics.modelfile`).

Notation (used inside the functions that implement each equation)
----------------------------------------------------------------
==================  ==========================================================================
``K``               number of mixture components
``D``               dimension of a state; ``D_in``/``D_out`` for GMR inputs/outputs
``pi_k``            mixing weight (prior) of component ``k``, shape ``(K,)``
``mu_k, Sigma_k``   component mean ``(D,)`` and covariance ``(D, D)``
``h_k(x)``          responsibility of component ``k`` for ``x`` (GMR/SEDS gating)
``W_k, c_k, C_k``   GMR regression matrix, offset and conditional covariance of component k
``x*``              attractor of a DS (world frame); every DS works on ``x - x*``
``A_k``             linear dynamics of SEDS component ``k`` (1/s); ``A_k + A_k^T < 0``
``B_k, C_k``        free factors of ``A_k = -(B_k B_k^T + m/2 I) + (C_k - C_k^T)``
``m``               stability margin: every eigenvalue of ``A_k + A_k^T`` is ``<= -m``
``Psi``             coupling function of the leader's (master's) state
``alpha, beta``     CDS speed gain and coupling strength
==================  ==========================================================================

Shapes: a state is ``(D,)``; batches ``(n_samples, D)``; trajectories ``(n_steps, D)``;
covariance stacks ``(K, D, D)``. Units are those of the data (metres and seconds for the
handover stack, millimetres for LASA); velocities are units per second.
"""

from .cds import CoupledDS, Height, Proximity, cds_rollout, cds_slave_velocity, cds_step
from .ds import Rollout, rollout, velocity_grid
from .errors import (
    ConvergenceError,
    DataError,
    ModelFileError,
    MotorResonanceError,
    NotFittedError,
    ShapeError,
    StabilityError,
)
from .gmm import GaussianMixture, GMMParams, fit_gmm, gmm_log_density, select_n_components_bic
from .gmr import GMRConditioner, gmr_conditioner, gmr_log_density, gmr_mean, gmr_predict
from .seds import SEDS, SEDSParams, preprocess_demonstrations, seds_fit, seds_velocity

__all__ = [
    "CoupledDS", "Height", "Proximity", "cds_rollout", "cds_slave_velocity", "cds_step",
    "Rollout", "rollout", "velocity_grid",
    "ConvergenceError", "DataError", "ModelFileError", "MotorResonanceError", "NotFittedError",
    "ShapeError", "StabilityError",
    "GaussianMixture", "GMMParams", "fit_gmm", "gmm_log_density", "select_n_components_bic",
    "GMRConditioner", "gmr_conditioner", "gmr_log_density", "gmr_mean", "gmr_predict",
    "SEDS", "SEDSParams", "preprocess_demonstrations", "seds_fit", "seds_velocity",
]
