"""Subject-wise cross-validation folds: which subjects each fold holds out.

No subject is ever on both sides of a fold. Three ways to say which subjects go together:

- **the dataset's own folds**: an optional ``DATASET/folds.csv`` with header ``subject,fold``,
  one row per subject of the manifest; the subjects sharing a ``fold`` value are held out
  together, folds in the order their value first appears. ``datasets/hhi`` ships the four
  splits its published tables use, so that every figure computed on it can be reproduced;
- **leave one subject out** (``"subject"``): one fold per subject, subjects sorted;
- **N folds** (an int): deterministic and balanced by trials, as scikit-learn's ``GroupKFold``
  does it: subjects in decreasing number of trials (ties by name) each go to the fold with the
  fewest trials so far (ties: the first such fold); each fold's subjects are then sorted.

Every fold is returned as a sorted tuple of the held-out subjects. :func:`contiguous_folds`
and :func:`write_dataset_folds` give a dataset its own folds (``resonance dataset synth
--folds N``: runs of consecutive dyads).
"""

from __future__ import annotations

from pathlib import Path

from dynamics.errors import DataError
from sim.data.recordings import Dataset, check_row_width, read_csv_rows
from sim.data.staging import StagedWrites

__all__ = ["FOLDS_FILE", "read_dataset_folds", "leave_one_subject_out", "balanced_folds",
           "contiguous_folds", "write_dataset_folds", "subject_folds"]

#: The optional file of a dataset that declares its own folds.
FOLDS_FILE = "folds.csv"


def read_dataset_folds(root: Path | str, subjects) -> tuple[tuple[str, ...], ...] | None:
    """The folds of ``root/folds.csv`` (None when the dataset has none).

    Parameters
    ----------
    root : Path
        The dataset folder.
    subjects : sequence of str
        The dataset's subjects: each must be in exactly one fold.

    Raises
    ------
    DataError
        Naming the file, the line and the field: a missing column, an empty cell, a subject
        the manifest does not have, a subject listed twice or not at all, a single fold.
    """
    path = Path(root) / FOLDS_FILE
    if not path.is_file():
        return None
    rows = read_csv_rows(path)
    if not rows:
        raise DataError("empty file; expected the header subject,fold", path, 1)
    header = [name.strip() for name in rows[0]]
    for name in ("subject", "fold"):
        if name not in header:
            raise DataError(f"missing column {name!r} (header: {','.join(header)})", path, 1,
                            name)
    index = {name: header.index(name) for name in ("subject", "fold")}
    known = set(subjects)
    folds: dict[str, list[str]] = {}
    seen: dict[str, int] = {}
    for line, row in enumerate(rows[1:], start=2):
        if not any(cell.strip() for cell in row):
            continue
        check_row_width(row, header, path, line)
        cells = {name: row[i].strip() for name, i in index.items()}
        for name, value in cells.items():
            if not value:
                raise DataError(f"empty {name}", path, line, name)
        subject, fold = cells["subject"], cells["fold"]
        if subject not in known:
            raise DataError(f"unknown subject {subject!r}; the manifest has "
                            f"{', '.join(sorted(known))}", path, line, "subject")
        if subject in seen:
            raise DataError(f"subject {subject!r} listed twice (first on line {seen[subject]})",
                            path, line, "subject")
        seen[subject] = line
        folds.setdefault(fold, []).append(subject)
    missing = sorted(known - set(seen))
    if missing:
        raise DataError(f"no fold for subject(s) {', '.join(missing)}", path, field="subject")
    if len(folds) < 2:
        raise DataError("a single fold: every subject would be held out at once", path,
                        field="fold")
    return tuple(tuple(sorted(members)) for members in folds.values())


def leave_one_subject_out(subjects) -> tuple[tuple[str, ...], ...]:
    """One fold per subject, sorted."""
    return tuple((subject,) for subject in sorted(set(subjects)))


def _check_fold_count(n_folds: int, n_subjects: int, root=None) -> None:
    """Refuse ``n_folds`` outside ``[2, n_subjects]`` (``root``: the dataset, for the message)."""
    if not 2 <= n_folds <= n_subjects:
        raise DataError(f"--folds {n_folds}: need 2 to {n_subjects} folds (one per subject at "
                        f"most)", root, field="folds")


def balanced_folds(trial_subjects, n_folds: int, root=None) -> tuple[tuple[str, ...], ...]:
    """``n_folds`` folds of subjects balanced by trials (see the module docstring).

    Parameters
    ----------
    trial_subjects : sequence of str
        The subject of every trial (one entry per trial).
    n_folds : int
        In ``[2, n_subjects]``.
    root : path-like, optional
        The dataset's folder, for the error's message.

    Raises
    ------
    DataError
        ``n_folds`` out of range.
    """
    counts: dict[str, int] = {}
    for subject in trial_subjects:
        counts[subject] = counts.get(subject, 0) + 1
    _check_fold_count(n_folds, len(counts), root)
    members: list[list[str]] = [[] for _ in range(n_folds)]
    load = [0] * n_folds
    for subject in sorted(counts, key=lambda s: (-counts[s], s)):
        lightest = load.index(min(load))
        members[lightest].append(subject)
        load[lightest] += counts[subject]
    return tuple(tuple(sorted(m)) for m in members)


def contiguous_folds(subjects, n_folds: int) -> tuple[tuple[str, ...], ...]:
    """``subjects``, in the order given, cut into ``n_folds`` runs of consecutive subjects,
    the first runs one subject longer where they do not divide evenly (24 dyads in two:
    ``dyad01`` to ``dyad12``, ``dyad13`` to ``dyad24``); each fold sorted.

    Raises
    ------
    DataError
        ``n_folds`` outside ``[2, n_subjects]``.
    """
    ordered = list(dict.fromkeys(subjects))
    if len(ordered) < 2:
        raise DataError(f"--folds {n_folds}: {len(ordered)} subject cannot be split into folds "
                        f"(cross-validation needs at least 2)", field="folds")
    _check_fold_count(n_folds, len(ordered))
    size, longer = divmod(len(ordered), n_folds)
    folds, start = [], 0
    for index in range(n_folds):
        end = start + size + (index < longer)
        folds.append(tuple(sorted(ordered[start:end])))
        start = end
    return tuple(folds)


def write_dataset_folds(root: Path | str, folds) -> Path:
    """Write ``root/folds.csv`` (header ``subject,fold``; the folds numbered from 1 in the
    order given, each ``folds[i]`` a sequence of subjects), beside its name first and then
    moved there, as the dataset's files are; returns its path."""
    path = Path(root) / FOLDS_FILE
    lines = ["subject,fold", *(f"{subject},{index}" for index, members in
                               enumerate(folds, start=1) for subject in members)]
    with StagedWrites() as files:
        files.write(path, "\n".join(lines) + "\n")
    return path


def subject_folds(dataset: Dataset, folds: str | int = "dataset"
                  ) -> tuple[tuple[tuple[str, ...], ...], str]:
    """The folds of ``dataset`` and a short description of how they were made.

    Parameters
    ----------
    folds : "dataset", "subject" or int
        ``"dataset"``: the dataset's ``folds.csv`` when it has one, else leave one subject out;
        ``"subject"``: leave one subject out; an int: that many balanced folds.

    Raises
    ------
    DataError
        Fewer than two subjects, a bad ``folds.csv``, or a fold count out of range.
    """
    subjects = dataset.subjects
    if len(subjects) < 2:
        raise DataError(f"cross-validation needs at least 2 subjects, got {len(subjects)}",
                        dataset.root, field="subject")
    if isinstance(folds, int):
        return (balanced_folds([tr.subject for tr in dataset.trials], folds, dataset.root),
                f"{folds} folds balanced by trials")
    if folds == "dataset" and dataset.root is not None:
        declared = read_dataset_folds(dataset.root, subjects)
        if declared is not None:
            return declared, f"the dataset's {FOLDS_FILE}"
    return leave_one_subject_out(subjects), "leave one subject out"
