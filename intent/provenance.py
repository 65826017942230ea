"""What a trained model remembers of its training recordings, to warn about data it is run on.

- Each training trial's **fingerprint** (:func:`trial_fingerprint`, of its leader samples and
  their times): a trial scored as held out though the model was trained on it is found
  wherever it is read from (a copied or extended dataset, an edited ``dataset.json``), not
  only in the dataset whose content hash the provenance names.
- The **sample rate** (Hz) of the training trials (:func:`sample_rate_hz`): the recognizer's
  evidence accumulates per sample, with its scale ``1 / tau`` measured in training samples, so
  a stream sampled faster than the training trials gives a reach more evidence than training
  calibrated for (placements may be taken for handovers) and a slower one less (handovers
  missed).
"""

from __future__ import annotations

import hashlib

import numpy as np

__all__ = ["trial_fingerprint", "trial_rate_hz", "sample_rate_hz", "training_record",
           "RATE_TOLERANCE", "FINGERPRINT_DECIMALS",
           "rate_mismatch", "training_trials_among"]

#: A stream's sample rate counts as the training rate's within this fraction of it.
RATE_TOLERANCE = 0.2


#: Decimals of the times (s) and positions (m) a fingerprint is taken at: those
#: :func:`sim.data.recordings.write_dataset` writes by default, so that a copy written again
#: (a Motive import keeps microseconds) has its trials' fingerprints.
FINGERPRINT_DECIMALS = (4, 5)


def trial_fingerprint(t, leader) -> str:
    """16 hex digits of the SHA-256 of a trial's times ``t (n,)`` (s) and leader samples
    ``leader (n, 3)`` (m), rounded to :data:`FINGERPRINT_DECIMALS`, as float64 (NaN where
    missing)."""
    times, positions = FINGERPRINT_DECIMALS
    digest = hashlib.sha256(np.round(np.asarray(t, dtype=np.float64), times).tobytes())
    digest.update(np.round(np.ascontiguousarray(leader, dtype=np.float64), positions).tobytes())
    return digest.hexdigest()[:16]


def trial_rate_hz(trial) -> float | None:
    """A trial's (a record with ``t``) sample rate, ``1 / median(dt)`` (Hz); None with fewer
    than two samples."""
    return 1.0 / float(np.median(np.diff(trial.t))) if len(trial.t) > 1 else None


def sample_rate_hz(trials) -> float | None:
    """The median over ``trials`` of each one's rate (:func:`trial_rate_hz`, Hz); None without
    a trial of two samples."""
    rates = [rate for rate in map(trial_rate_hz, trials) if rate is not None]
    return float(np.median(rates)) if rates else None


def training_record(trials) -> dict:
    """What a model's provenance keeps of its training ``trials``: ``{"training_trials":
    [fingerprint, ...], "sample_rate_hz": float or None}``."""
    return {"training_trials": sorted(trial_fingerprint(trial.t, trial.leader)
                                      for trial in trials),
            "sample_rate_hz": sample_rate_hz(trials)}


def rate_mismatch(provenance, rate_hz: float | None) -> float | None:
    """The training rate (Hz) of a model's ``provenance`` when ``rate_hz`` is off it by more
    than :data:`RATE_TOLERANCE`; None when it is not, or either rate is unknown (a model
    trained before the rate was kept)."""
    trained = provenance.get("sample_rate_hz")
    if trained is None or rate_hz is None:
        return None
    return float(trained) if abs(rate_hz / trained - 1.0) > RATE_TOLERANCE else None


def training_trials_among(provenance, trials) -> int | None:
    """How many of ``trials`` are among a model's training trials (their fingerprints in
    ``provenance``); None for a model trained before the fingerprints were kept."""
    known = provenance.get("training_trials")
    if known is None:
        return None
    known = set(known)
    return sum(trial_fingerprint(trial.t, trial.leader) in known for trial in trials)
