"""The trained handover model: everything the follower needs, in one validated file.

A :class:`HandoverModel` holds the Kalman filter's noise model, the two leader DS (handover and
place) with their calibrated likelihood readouts, one of the two couplings of
:mod:`dynamics.couplings` with the follower DS (the meeting coupling, :mod:`dynamics.meeting`:
coupling GMM over ``[Psi, lambda, mu]`` with ``Psi = [progress, speed]`` of the leader's reach;
or the paper's, :class:`dynamics.cds.CoupledDS`: coupling GMM over ``[Psi, x_F]`` with ``Psi =
[proximity, height]`` of the leader's hand relative to the handover point), the recognizer and
gate settings, the command limit and the provenance. It is saved as one model file of kind
``handover-model`` (see :mod:`dynamics.modelfile`) whose ``coupling`` table names the coupling
(``kind``: ``meeting`` or ``paper``), and exported to the text layout of EPFL's C++
``coupled-dynamical-systems`` package by :mod:`intent.export`.
"""

from __future__ import annotations

import json
import types
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dynamics._checks import finite_number, finite_point
from dynamics.cds import CoupledDS, ProximityHeight
from dynamics.couplings import COUPLING_KINDS, coupling_kind
from dynamics.errors import ModelFileError
from dynamics.gmm import GMMParams
from dynamics.gmr import gmr_conditioner
from dynamics.meeting import LeaderPhase, MeetingDS
from dynamics.modelfile import (
    coupling_function_from_json,
    coupling_function_to_json,
    gmm_from_arrays,
    gmm_to_arrays,
    read_model,
    seds_from_arrays,
    seds_to_arrays,
    write_model,
)

from .gate import GateConfig
from .kalman import KalmanConfig
from .recognizer import LeaderModel, RecognizerConfig

__all__ = ["KIND", "HandoverModel", "save_handover_model", "load_handover_model"]

KIND = "handover-model"
#: The largest follower command speed a model may ask for (m/s); training's default is 1.5.
MAX_COMMAND_SPEED_M_S = 2.0
#: Recognizer settings a bundle must carry (older bundles had one evidence offset instead).
_CALIBRATION_KEYS = ("phase_reach_m", "phase_edges", "phase_gains", "phase_offsets")
#: Dimensions of each coupling's joint GMM: ``[progress, speed, lambda, mu]`` and
#: ``[proximity, height, x_F (3)]``.
_COUPLING_DIMS = {"meeting": 4, "paper": 5}


@dataclass(frozen=True, eq=False)
class HandoverModel:
    """The model bundle.

    Attributes
    ----------
    kalman : KalmanConfig
    leader_handover, leader_place : LeaderModel
        Leader DS of each action (m and m/s) with their likelihood readouts, both in the onset
        frame of the same ``onset_reference`` (or both in the world frame).
    cds : MeetingDS or CoupledDS
        The coupling with the follower DS: the meeting coupling about the handover point, or
        the paper's, whose master is the leader-handover DS and whose coupling function is
        :class:`dynamics.cds.ProximityHeight` about the handover point.
    coupling_gmm : GMMParams
        The joint coupling GMM that ``cds.coupling`` conditions: over ``[progress, speed,
        lambda, mu]`` (meeting) or ``[proximity, height, x_F, y_F, z_F]`` (paper).
    recognizer : RecognizerConfig
    gate : GateConfig
    max_command_speed : float
        Bound on the follower velocity command (m/s).
    provenance : mapping
        Dataset path and content hash, seed, package version, training summary.
    grip_offset : ndarray, shape (3,)
        The follower's hand minus the leader's at the exchange (m, the mean over the training
        handovers: both hold the object), which the robot's scene needs whatever the coupling.
        The meeting coupling's own ``offset`` (given as None, it is taken from there; given,
        it must equal it); a paper-coupling model must be given it.
    """

    kalman: KalmanConfig
    leader_handover: LeaderModel
    leader_place: LeaderModel
    cds: MeetingDS
    coupling_gmm: GMMParams
    recognizer: RecognizerConfig
    gate: GateConfig
    max_command_speed: float = 1.5
    provenance: types.MappingProxyType = field(default_factory=dict)
    grip_offset: np.ndarray | None = None

    def __post_init__(self):
        kind = coupling_kind(self.cds)
        if kind == "meeting":
            if self.grip_offset is not None and not np.array_equal(self.grip_offset,
                                                                   self.cds.offset):
                raise ValueError("the grip offset must be the meeting coupling's")
            object.__setattr__(self, "grip_offset", self.cds.offset)
        elif self.grip_offset is None:
            raise ValueError("a paper-coupling model needs its grip offset")
        else:
            object.__setattr__(self, "grip_offset", finite_point("grip offset",
                                                                 self.grip_offset, 3))
        if self.coupling_gmm.n_dims != _COUPLING_DIMS[kind]:
            raise ValueError(f"the {kind} coupling's GMM must be {_COUPLING_DIMS[kind]}-D, got "
                             f"{self.coupling_gmm.n_dims}-D")
        if kind == "paper":
            if not isinstance(self.cds.psi, ProximityHeight):
                raise ValueError("the paper's coupling reads Psi = [proximity, height] "
                                 "(ProximityHeight)")
            master, leader = self.cds.master, self.leader_handover.ds
            if not (np.array_equal(self.cds.psi.center, leader.attractor) and all(
                    np.array_equal(getattr(master, name), getattr(leader, name))
                    for name in ("priors", "means", "covariances", "A", "velocity_covariances",
                                 "attractor"))):
                raise ValueError("the paper's coupling must couple to the leader-handover DS, "
                                 "about its attractor (the handover point)")
        for name in ("leader_handover", "leader_place"):
            n_dims = getattr(self, name).ds.n_dims
            if n_dims != 3:
                raise ValueError(f"the {name} DS must be 3-D (the wrist), got {n_dims}-D")
        references = [m.onset_reference for m in (self.leader_handover, self.leader_place)]
        if (references[0] is None) != (references[1] is None) or (
                references[0] is not None and not np.array_equal(*references)):
            raise ValueError("both leader models must read positions in the same frame")
        object.__setattr__(self, "max_command_speed", finite_number(
            "max_command_speed", self.max_command_speed, 0.0, MAX_COMMAND_SPEED_M_S,
            low_open=True))
        reach = self.leader_handover.reach_m
        if references[0] is not None and not np.isclose(self.recognizer.phase_reach_m, reach):
            raise ValueError(f"the evidence calibration's reach ({self.recognizer.phase_reach_m} "
                             f"m) must be the handover model's ({reach} m)")
        object.__setattr__(self, "provenance", types.MappingProxyType(
            json.loads(json.dumps(dict(self.provenance)))))

    @property
    def coupling_kind(self) -> str:
        """``"meeting"`` or ``"paper"`` (:mod:`dynamics.couplings`)."""
        return coupling_kind(self.cds)

    @property
    def handover_point(self) -> np.ndarray:
        """The leader-handover attractor (m)."""
        return self.leader_handover.ds.attractor

    @property
    def place_point(self) -> np.ndarray:
        """The leader-place attractor (m)."""
        return self.leader_place.ds.attractor


def _optional_list(array) -> list | None:
    return None if array is None else np.asarray(array).tolist()


def _config_dict(config) -> dict:
    return {name: getattr(config, name) for name in config.__dataclass_fields__}


def save_handover_model(path, model: HandoverModel) -> Path:
    """Write the bundle as one ``.npz`` model file of kind ``handover-model``."""
    arrays = {**seds_to_arrays(model.leader_handover.ds, "leader_handover"),
              **seds_to_arrays(model.leader_place.ds, "leader_place"),
              **seds_to_arrays(model.cds.slave, "follower"),
              **gmm_to_arrays(model.coupling_gmm, "coupling")}
    meta = {
        "kalman": _config_dict(model.kalman),
        "recognizer": _config_dict(model.recognizer),
        "gate": _config_dict(model.gate),
        "likelihood": {"handover_covariance_inflation": model.leader_handover.covariance_inflation,
                       "place_covariance_inflation": model.leader_place.covariance_inflation,
                       "onset_reference": _optional_list(model.leader_handover.onset_reference),
                       "handover_reach_m": model.leader_handover.reach_m,
                       "place_reach_m": model.leader_place.reach_m},
        "coupling": _coupling_table(model),
        "max_command_speed": model.max_command_speed,
        "frames": {"world": "the dataset's capture frame: z up, +y from leader toward follower",
                   "ds": "each DS works on x - x* of its own attractor",
                   "onset": "leader DS read x - (1 - w) (origin - onset_reference), origin = "
                            "where the movement began, w = min(|x - origin| / reach_m, 1)"},
        "provenance": dict(model.provenance),
    }
    return write_model(path, KIND, arrays, meta)


def _coupling_table(model: HandoverModel) -> dict:
    """The header's ``coupling`` table: which coupling, and what it needs besides its GMM."""
    cds = model.cds
    table = {"kind": coupling_kind(cds), "in_idx": cds.coupling.in_idx.tolist(),
             "out_idx": cds.coupling.out_idx.tolist(), "alpha": cds.alpha, "beta": cds.beta}
    if table["kind"] == "meeting":
        return {**table, "handover_point": cds.phase.center.tolist(),
                "offset": cds.offset.tolist()}
    return {**table, "coupling_function": coupling_function_to_json(cds.psi),
            "grip_offset": model.grip_offset.tolist()}


def _coupling(coupling: dict, coupling_gmm: GMMParams, leader_handover, follower, path):
    """The coupling of a bundle from its header table (values go to the records as read, which
    validate them)."""
    conditioner = gmr_conditioner(coupling_gmm, coupling["in_idx"], coupling["out_idx"])
    if coupling["kind"] == "meeting":
        return MeetingDS(LeaderPhase(coupling["handover_point"]), conditioner, follower,
                         coupling["offset"], coupling["alpha"], coupling["beta"])
    psi = coupling_function_from_json(coupling["coupling_function"], path)
    return CoupledDS(leader_handover, conditioner, follower, psi, coupling["alpha"],
                     coupling["beta"])


def _table(header: dict, name: str, path) -> dict:
    table = header.get(name)
    if not isinstance(table, dict):
        raise ModelFileError(path, f"header has no '{name}' table")
    return table


def _settings(header: dict, name: str, record, path) -> dict:
    """The header's ``name`` table as keyword arguments of ``record`` (a config dataclass):
    a key it does not have is named, not passed on."""
    table = _table(header, name, path)
    unknown = sorted(set(table) - set(record.__dataclass_fields__))
    if unknown:
        raise ModelFileError(path, f"unknown setting '{unknown[0]}' in the header's '{name}' "
                                   "table")
    return table


def _provenance(header: dict, path) -> dict:
    provenance = header.get("provenance", {})
    if not isinstance(provenance, dict):
        raise ModelFileError(path, "the header's 'provenance' is not a table")
    return provenance


def load_handover_model(path) -> HandoverModel:
    """Read and validate a bundle; any problem raises :class:`ModelFileError`."""
    header, arrays = read_model(path, {KIND})
    leader_h = seds_from_arrays(arrays, "leader_handover", path)
    leader_p = seds_from_arrays(arrays, "leader_place", path)
    follower = seds_from_arrays(arrays, "follower", path)
    coupling_gmm = gmm_from_arrays(arrays, "coupling", path)
    coupling = _table(header, "coupling", path)
    likelihood = _table(header, "likelihood", path)
    recognizer = _table(header, "recognizer", path)
    kind = coupling.get("kind")
    out_idx = coupling.get("out_idx")
    if (kind not in COUPLING_KINDS or not isinstance(out_idx, list)
            or len(out_idx) != _COUPLING_DIMS[kind] - 2
            or (kind == "paper" and "grip_offset" not in coupling)
            or not set(_CALIBRATION_KEYS) <= set(recognizer)):
        raise ModelFileError(path, "its coupling or its evidence calibration is from an earlier "
                                   "motor-resonance: retrain it with resonance train")
    # Every value goes to its record as read: the records validate it (finite, in range, of
    # the right type; nothing is converted from a string or truncated).
    try:
        reference = likelihood.get("onset_reference")
        handover = LeaderModel(leader_h, likelihood["handover_covariance_inflation"],
                               reference, likelihood.get("handover_reach_m", np.nan))
        cds = _coupling(coupling, coupling_gmm, leader_h, follower, path)
        return HandoverModel(
            kalman=KalmanConfig(**_settings(header, "kalman", KalmanConfig, path)),
            leader_handover=handover,
            leader_place=LeaderModel(leader_p, likelihood["place_covariance_inflation"],
                                     reference, likelihood.get("place_reach_m", np.nan)),
            cds=cds, coupling_gmm=coupling_gmm,
            recognizer=RecognizerConfig(**_settings(header, "recognizer", RecognizerConfig,
                                                    path)),
            gate=GateConfig(**_settings(header, "gate", GateConfig, path)),
            max_command_speed=header.get("max_command_speed", np.nan),
            provenance=_provenance(header, path),
            grip_offset=coupling["grip_offset"] if kind == "paper" else None)
    except ModelFileError:
        raise
    except KeyError as error:
        raise ModelFileError(path, f"invalid handover model: the header lacks {error}") from None
    except (TypeError, ValueError) as error:
        raise ModelFileError(path, f"invalid handover model: {error}") from None
