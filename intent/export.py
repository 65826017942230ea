"""The handover model's coupled DS in the text layout of EPFL's ``coupled-dynamical-systems``.

EPFL's C++ package (Shukla & Billard's coupled dynamical systems, github.com/epfl-lasa/
coupled-dynamical-systems) runs a master DS, a coupling and a slave DS, each a GMM read from a
text file by its ``GMR`` class: ``K``, ``D``, the ``K`` priors, the means as ``D`` rows of
``K``, then ``K`` blocks of ``D x D`` covariances, whitespace-separated. ``GMRDynamics`` reads a
DS as a GMM over ``[x - x*, xdot]`` and regresses the second half on the first; the coupling
``GMR`` regresses the slave's state (its last dimensions) on the coupling function's values
(its first). Numbers are written with 17 significant digits, so a float64 reads back exactly.

**The paper's coupling exports as a coupled DS that runs.** ``masterGMM.txt`` is the
leader-handover DS (as a plain DS of ``x_L - h``: the onset frame in which the recognizer reads
it is not part of the export) and ``slaveGMM.txt`` the follower DS, each over ``[x - x*, xdot]``
(6-D) in its own attractor's frame; ``cplGMM.txt`` is *one joint GMM over both of the paper's
coupling functions and the follower's hand*, ``[proximity, height, x_F - x_F*]`` (5-D), ``Psi``
of the master's relative state ``x_L - h``: ``proximity = ||(x_L - h)_xy||``, ``height = (x_L -
h)_z``. One joint GMM rather than the paper's two 1-D couplings (proximity to proximity, height
to height): the follower DS moves a 3-D hand and needs a 3-D desired position, which two 1-D
couplings do not give (they leave the hand's direction in the horizontal plane free and lose how
proximity and height vary together), and EPFL's controller conditions one coupling GMM, whose
inputs are the coupling function's outputs (of any dimension) and whose outputs are the whole
slave state. ``frames.json`` gives the attractors, ``Psi``, ``alpha``, ``beta`` and the loop:

    Psi = [||(x_L - h)_xy||, (x_L - h)_z]
    x_F_rel^d = GMR_cpl(Psi)                                  (x_F_rel = x_F - x_F*)
    x_F_rel += dt * alpha * GMR_slave(beta * (x_F_rel - x_F_rel^d))
    x_L_rel += dt * GMR_master(x_L_rel)                        (a simulated leader only)

which is the project's :func:`dynamics.cds.cds_rollout` step for step (a test runs it from the
files alone). Two things in EPFL's public C++ to know before running it there: its
``GMR::getGMROutput`` weighs the components by their densities alone, without the priors the
file carries (it reads and prints them), which is the right GMR only for equal priors; and its
``CDSController::Update`` is specialised to that repository's position-orientation task (it
zeroes ``Psi`` below 0.02, overwrites the desired slave state with an orientation profile and
queries the coupling with the master's state), so the loop above is to be run with its ``GMR``
and ``GMRDynamics`` classes rather than that controller.

**The meeting coupling does not export as an EPFL coupling.** Its ``Psi = [progress, speed]``
needs the leader's velocity and where the movement began, and its outputs ``[lambda, mu]`` are
the follower's fractions along the meeting line from where the follower's hand was to the
leader's hand plus the grip offset, not a follower state: EPFL's loop cannot compute either.
Its master and slave DS export as above, its GMM as ``meetingGMM.txt`` (same layout, for
reference), and no ``cplGMM.txt`` is written; ``frames.json`` says so (``"runnable": false``).
"""

from __future__ import annotations

import json

import numpy as np

from dynamics.gmm import GMMParams

from .bundle import HandoverModel

__all__ = ["COUPLING_FILES", "gmm_text", "epfl_coupling_gmm", "export_note", "cds_text_files"]

#: The coupling's file of an export, by coupling: one of them is written.
COUPLING_FILES = ("cplGMM.txt", "meetingGMM.txt")

#: What a meeting-coupling export leaves out, and why (``frames.json`` and the command say it).
MEETING_NOTE = ("the meeting coupling is not an EPFL coupling: its Psi = [progress, speed] "
                "needs the leader's velocity and where the movement began, and its outputs "
                "[lambda, mu] are fractions along the meeting line, not a follower state; the "
                "master and slave DS are exported, the meeting GMM as meetingGMM.txt, no "
                "cplGMM.txt (train with --coupling paper for a coupled DS that runs)")


def gmm_text(params: GMMParams) -> str:
    """EPFL's text layout of one GMM: K, D, the priors, Mu as D rows of K, then K D x D
    blocks."""
    def row(values) -> str:
        return " ".join(f"{v:.17g}" for v in values)

    rows = [str(params.n_components), str(params.n_dims), row(params.priors)]
    rows += [row(values) for values in params.means.T]
    for cov in params.covariances:
        rows += [row(values) for values in cov]
    return "\n".join(rows) + "\n"


def epfl_coupling_gmm(model: HandoverModel) -> GMMParams:
    """The paper's coupling GMM as EPFL's controller reads it: over ``[proximity, height,
    x_F - x_F*]``, the follower's hand in its DS's attractor frame (m)."""
    if model.coupling_kind != "paper":
        raise ValueError(export_note(model))
    shift = np.concatenate([np.zeros(2), model.cds.slave.attractor])
    gmm = model.coupling_gmm
    return GMMParams(gmm.priors, gmm.means - shift, gmm.covariances)


def export_note(model: HandoverModel) -> str | None:
    """Why the model's coupling is not exported as a runnable EPFL coupling (None when it
    is)."""
    return MEETING_NOTE if model.coupling_kind == "meeting" else None


def cds_text_files(model: HandoverModel) -> dict[str, str]:
    """The export as ``{file name: text}`` (the caller writes them; see the module docstring):
    ``masterGMM.txt``, ``slaveGMM.txt``, ``frames.json`` and ``cplGMM.txt`` (paper's coupling)
    or ``meetingGMM.txt`` (meeting coupling)."""
    master, slave = model.leader_handover.ds, model.cds.slave
    frames = {"coupling": model.coupling_kind,
              "runnable": model.coupling_kind == "paper",
              "units": "m, m/s; the dataset's capture frame: z up, +y from leader toward "
                       "follower",
              "master": {"file": "masterGMM.txt", "attractor_m": master.attractor.tolist(),
                         "dims": ["x", "y", "z", "xdot", "ydot", "zdot"],
                         "state": "x_L - attractor_m (the leader's hand about the handover "
                                  "point)"},
              "slave": {"file": "slaveGMM.txt", "attractor_m": slave.attractor.tolist(),
                        "dims": ["x", "y", "z", "xdot", "ydot", "zdot"],
                        "state": "x_F - attractor_m"},
              "alpha": model.cds.alpha, "beta": model.cds.beta}
    files = {"masterGMM.txt": gmm_text(master.joint_gmm()),
             "slaveGMM.txt": gmm_text(slave.joint_gmm())}
    if model.coupling_kind == "paper":
        frames["coupling_gmm"] = {
            "file": "cplGMM.txt", "dims": ["proximity", "height", "x", "y", "z"],
            "inputs": 2,
            "psi": "proximity = ||(x_L - master.attractor_m)[x, y]||, height = (x_L - "
                   "master.attractor_m)[z]",
            "outputs": "x_F - slave.attractor_m",
            "form": "one joint GMM over both coupling functions and the follower's hand"}
        frames["loop"] = ["Psi = psi(x_L_rel)", "x_F_rel_desired = GMR_cpl(Psi)",
                          "x_F_rel += dt * alpha * GMR_slave(beta * (x_F_rel - "
                          "x_F_rel_desired))",
                          "x_L_rel += dt * GMR_master(x_L_rel)  (a simulated leader only)"]
        frames["epfl_notes"] = [
            "GMR::getGMROutput ignores the priors in the files (right for equal priors only)",
            "CDSController::Update is specialised to a position-orientation task: run the loop "
            "with the GMR and GMRDynamics classes"]
        files["cplGMM.txt"] = gmm_text(epfl_coupling_gmm(model))
    else:
        frames["meeting_gmm"] = {"file": "meetingGMM.txt",
                                 "dims": ["progress", "speed_m_s", "lambda", "mu"],
                                 "offset_m": model.cds.offset.tolist(),
                                 "handover_point_m": model.cds.phase.center.tolist()}
        frames["not_exported"] = MEETING_NOTE
        files["meetingGMM.txt"] = gmm_text(model.coupling_gmm)
    files["frames.json"] = json.dumps(frames, indent=2) + "\n"
    return files
