"""sim.data.folds: subject-wise folds never share a subject; the dataset's own folds."""

import pytest

from dynamics.errors import DataError
from sim.commands.demo import SHIPPED_DATASET
from sim.data.folds import (
    balanced_folds,
    contiguous_folds,
    leave_one_subject_out,
    subject_folds,
    write_dataset_folds,
)
from sim.data.recordings import read_dataset, write_dataset


def _partition(folds, subjects):
    flat = [s for fold in folds for s in fold]
    return len(flat) == len(set(flat)) and set(flat) == set(subjects)


def test_the_shipped_folds_are_the_published_splits():
    dataset = read_dataset(SHIPPED_DATASET)
    folds, how = subject_folds(dataset)
    assert folds == (("dyad07", "dyad08"), ("dyad01", "dyad04"), ("dyad02", "dyad03"),
                     ("dyad05", "dyad06"))
    assert "folds.csv" in how
    assert _partition(folds, dataset.subjects)
    loso, how = subject_folds(dataset, "subject")
    assert loso == tuple((s,) for s in dataset.subjects) and how == "leave one subject out"


def test_balanced_folds_partition_the_subjects_by_trials():
    # Subject a has 5 trials, b 4, c and d 2, e 1: a | b | c+d+e by trials (5, 4, 5).
    subjects = ["a"] * 5 + ["b"] * 4 + ["c", "c", "d", "d", "e"]
    folds = balanced_folds(subjects, 3)
    assert folds == (("a",), ("b", "e"), ("c", "d"))
    assert _partition(folds, set(subjects))
    assert balanced_folds(list(reversed(subjects)), 3) == folds
    assert leave_one_subject_out(subjects) == (("a",), ("b",), ("c",), ("d",), ("e",))
    with pytest.raises(DataError, match="need 2 to 5 folds"):
        balanced_folds(subjects, 6)


def test_contiguous_folds_are_runs_of_the_given_order_and_read_back(tmp_path):
    names = [f"dyad{i:02d}" for i in range(1, 8)] + ["dyad100"]
    folds = contiguous_folds(names, 3)
    # Eight in three: runs of 3, 3 and 2, in the order given (dyad100 last, not after dyad10).
    assert folds == (("dyad01", "dyad02", "dyad03"), ("dyad04", "dyad05", "dyad06"),
                     ("dyad07", "dyad100"))
    assert _partition(folds, names)
    for wrong in (1, 9):
        with pytest.raises(DataError, match=f"--folds {wrong}: need 2 to 8 folds"):
            contiguous_folds(names, wrong)
    with pytest.raises(DataError, match="--folds 2: 1 subject cannot be split into folds"):
        contiguous_folds(["dyad01"], 2)
    dataset = read_dataset(SHIPPED_DATASET)
    root = tmp_path / "data"
    write_dataset(root, dataset.trials)
    split = contiguous_folds(dataset.subjects, 2)
    assert write_dataset_folds(root, split) == root / "folds.csv"
    assert subject_folds(read_dataset(root)) == (split, "the dataset's folds.csv")


@pytest.mark.parametrize("text, message", [
    ("subject\ns1\n", "line 1, field 'fold': missing column 'fold'"),
    ("subject,fold\ns1,1\nnobody,2\n", "line 3, field 'subject': unknown subject 'nobody'"),
    ("subject,fold\ns1,1\ns1,2\n", "line 3, field 'subject': subject 's1' listed twice"),
    ("subject,fold\ns1,1\n", "no fold for subject\\(s\\) s2"),
    ("subject,fold\ns1,1\ns2,1\n", "a single fold"),
    ("subject,fold\ns1,\ns2,1\n", "line 2, field 'fold': empty fold"),
])
def test_a_bad_folds_file_is_located(tmp_path, text, message):
    dataset = read_dataset(SHIPPED_DATASET)
    two = [tr for tr in dataset.trials if tr.subject in ("dyad01", "dyad02")][:2]
    trials = [type(tr)(tr.trial_id, tr.label, f"s{i + 1}", tr.t, tr.leader, tr.follower)
              for i, tr in enumerate(two)]
    root = tmp_path / "data"
    write_dataset(root, trials)
    (root / "folds.csv").write_text(text)
    with pytest.raises(DataError, match=message):
        subject_folds(read_dataset(root))
    (root / "folds.csv").unlink()
    assert subject_folds(read_dataset(root)) == ((("s1",), ("s2",)), "leave one subject out")


def test_too_few_subjects_or_folds_name_the_dataset(tmp_path):
    """Both once named no folder (``field 'subject': cross-validation needs ...``)."""
    dataset = read_dataset(SHIPPED_DATASET)
    one = tmp_path / "one"
    write_dataset(one, [tr for tr in dataset.trials if tr.subject == "dyad01"])
    with pytest.raises(DataError, match=rf"^{one}, field 'subject': cross-validation needs at "
                                        r"least 2 subjects, got 1$"):
        subject_folds(read_dataset(one))
    with pytest.raises(DataError, match=rf"^{SHIPPED_DATASET}, field 'folds': --folds 9: need 2 "
                                        r"to 8 folds"):
        subject_folds(read_dataset(SHIPPED_DATASET), 9)
