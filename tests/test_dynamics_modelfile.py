import json
import zipfile

import numpy as np
import pytest

from dynamics.cds import CoupledDS, Height, Proximity, ProximityHeight, cds_slave_velocity
from dynamics.errors import ModelFileError
from dynamics.gmm import GMMParams, gmm_log_density
from dynamics.gmr import gmr_conditioner
from dynamics.modelfile import (
    HEADER_KEY,
    load_cds,
    load_gmm,
    load_seds,
    read_model,
    save_cds,
    save_gmm,
    save_seds,
    seds_to_arrays,
    write_model,
)
from dynamics.seds import SEDSParams, seds_velocity, stable_matrix


def _seds(rng, n_dims=3, attractor=None):
    K = 3
    return SEDSParams(
        priors=np.full(K, 1 / K), means=rng.normal(0, 0.2, (K, n_dims)),
        covariances=np.stack([0.05 * np.eye(n_dims)] * K),
        A=stable_matrix(rng.normal(size=(K, n_dims, n_dims)),
                        rng.normal(size=(K, n_dims, n_dims)), 0.1),
        velocity_covariances=np.stack([0.01 * np.eye(n_dims)] * K),
        attractor=np.zeros(n_dims) if attractor is None else attractor)


def _coupling_gmm():
    means = np.array([[0.0, 0.42, 0.0, 0.25], [0.4, 0.75, 0.05, 0.1]])
    return GMMParams(np.array([0.4, 0.6]), means,
                     np.stack([np.diag([0.01, 0.001, 0.002, 0.001])] * 2))


def _coupling_gmm5():
    means = np.array([[0.0, 0.25, 0.42, 0.0, 0.25], [0.4, 0.1, 0.75, 0.05, 0.1]])
    return GMMParams(np.array([0.4, 0.6]), means,
                     np.stack([np.diag([0.01, 0.01, 0.001, 0.002, 0.001])] * 2))


def test_gmm_round_trip_gives_the_same_densities(rng, tmp_path):
    params = _coupling_gmm()
    path = save_gmm(tmp_path / "g.npz", params, {"provenance": {"seed": 3}})
    X = rng.normal(size=(20, 4))
    np.testing.assert_array_equal(gmm_log_density(load_gmm(path), X), gmm_log_density(params, X))
    header, _ = read_model(path, {"gmm"})
    assert header["provenance"] == {"seed": 3} and header["format_version"] == 1


def test_seds_round_trip_gives_the_same_velocities(rng, tmp_path):
    params = _seds(rng, attractor=np.array([0.1, 0.2, 0.3]))
    path = save_seds(tmp_path / "model.seds", params, {"hyperparameters": {"K": 3}})
    assert path == tmp_path / "model.seds"
    X = rng.normal(size=(50, 3))
    np.testing.assert_array_equal(seds_velocity(load_seds(path), X), seds_velocity(params, X))


@pytest.mark.parametrize("psi,n_in", [(Proximity(np.array([0.4, 0.0, 0.25])), 1),
                                      (Height(), 1),
                                      (ProximityHeight(np.array([0.4, 0.0, 0.25])), 2)])
def test_cds_round_trip_gives_the_same_commands(rng, tmp_path, psi, n_in):
    gmm = _coupling_gmm() if n_in == 1 else _coupling_gmm5()
    cond = gmr_conditioner(gmm, list(range(n_in)), [n_in, n_in + 1, n_in + 2])
    cds = CoupledDS(_seds(rng, attractor=np.array([0.4, 0.0, 0.25])), cond, _seds(rng), psi,
                    1.5, 0.8)
    loaded, loaded_gmm = load_cds(save_cds(tmp_path / "c.npz", cds, gmm))
    X_m, X_s = rng.normal(size=(30, 3)), rng.normal(size=(30, 3))
    for a, b in zip(cds_slave_velocity(cds, X_m, X_s), cds_slave_velocity(loaded, X_m, X_s),
                    strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-12)
    assert (loaded.alpha, loaded.beta) == (1.5, 0.8)
    with pytest.raises(ValueError, match="ProximityHeight are serialisable"):
        save_cds(tmp_path / "x.npz", CoupledDS(cds.master, cds.coupling, cds.slave,
                                               lambda X: X[:, :n_in]), gmm)


def test_a_proximity_height_reading_the_height_in_the_world_is_refused(rng, tmp_path):
    from dynamics.modelfile import HEADER_KEY, read_model

    center = np.array([0.4, 0.0, 0.25])
    gmm = _coupling_gmm5()
    cds = CoupledDS(_seds(rng, attractor=center), gmr_conditioner(gmm, [0, 1], [2, 3, 4]),
                    _seds(rng), ProximityHeight(center))
    header, arrays = read_model(save_cds(tmp_path / "c.npz", cds, gmm), {"cds"})
    # Files from before the height was read relative to the handover point.
    del header["cds"]["coupling_function"]["height"]
    np.savez(tmp_path / "old.npz", **{HEADER_KEY: np.array(json.dumps(header))}, **arrays)
    with pytest.raises(ModelFileError, match="height in the world frame.*retrain it"):
        load_cds(tmp_path / "old.npz")


def _write_raw(path, header, arrays):
    with path.open("wb") as stream:
        entries = dict(arrays)
        if header is not None:
            entries[HEADER_KEY] = np.array(header if isinstance(header, str)
                                           else json.dumps(header))
        np.savez(stream, **entries)
    return path


def _good(rng, tmp_path):
    path = save_seds(tmp_path / "good.npz", _seds(rng))
    header, arrays = read_model(path, {"seds"})
    return header, dict(arrays)


def test_loader_error_paths(rng, tmp_path):
    header, arrays = _good(rng, tmp_path)
    with pytest.raises(ModelFileError, match="missing.npz: no such model file"):
        load_seds(tmp_path / "missing.npz")
    (tmp_path / "text.npz").write_text("hello")
    with pytest.raises(ModelFileError, match=r"text.npz: not a model file \(.npz\)"):
        load_seds(tmp_path / "text.npz")
    np.save(tmp_path / "bare.npy", np.zeros(3))
    with pytest.raises(ModelFileError, match="bare .npy array"):
        load_seds(tmp_path / "bare.npy")
    cases = [
        (None, arrays, f"missing '{HEADER_KEY}' entry"),
        ("{not json", arrays, "header is not valid JSON"),
        ("[1, 2]", arrays, "header is not a JSON object"),
        ({**header, "format_version": 99}, arrays, "unsupported format_version 99"),
        ({**header, "kind": "pickle"}, arrays, "kind 'pickle' is not one of"),
        ({k: v for k, v in header.items() if k != "arrays"}, arrays, "no 'arrays' table"),
        (header, {k: v for k, v in arrays.items() if k != "seds/A"},
         "array 'seds/A' is listed but missing"),
        (header, {**arrays, "seds/A": arrays["seds/A"][:2]}, "array 'seds/A' has shape"),
        (header, {**arrays, "seds/means": np.full_like(arrays["seds/means"], np.nan)},
         "array 'seds/means' has non-finite values"),
    ]
    for i, (bad_header, bad_arrays, message) in enumerate(cases):
        path = _write_raw(tmp_path / f"bad{i}.npz", bad_header, bad_arrays)
        with pytest.raises(ModelFileError, match=message):
            load_seds(path)


def test_pickled_entries_are_refused(rng, tmp_path):
    header, arrays = _good(rng, tmp_path)
    header["arrays"]["evil"] = {"shape": []}
    path = tmp_path / "pickle.npz"
    with path.open("wb") as stream:
        np.savez(stream, **{HEADER_KEY: np.array(json.dumps(header))}, **arrays,
                 evil=np.array({"payload": 1}, dtype=object))
    with pytest.raises(ModelFileError, match="unreadable entry"):
        load_seds(path)
    with pytest.raises(ValueError, match="only numeric arrays"):
        write_model(tmp_path / "w.npz", "seds", {"evil": np.array([object()])})


def test_invalid_parameters_are_refused_on_load(rng, tmp_path):
    header, arrays = _good(rng, tmp_path)
    unstable = np.array(arrays["seds/A"])
    unstable[0] = np.eye(3)
    _write_raw(tmp_path / "unstable.npz", header, {**arrays, "seds/A": unstable})
    with pytest.raises(ModelFileError, match="invalid SEDS model 'seds': unstable SEDS"):
        load_seds(tmp_path / "unstable.npz")
    cov = np.array(arrays["seds/covariances"])
    cov[1] = -np.eye(3)
    _write_raw(tmp_path / "cov.npz", header, {**arrays, "seds/covariances": cov})
    with pytest.raises(ModelFileError, match=r"covariances\[1\] is not positive definite"):
        load_seds(tmp_path / "cov.npz")
    priors = np.array([0.5, 0.5, 0.5])
    _write_raw(tmp_path / "priors.npz", header, {**arrays, "seds/priors": priors})
    with pytest.raises(ModelFileError, match="priors must be positive and sum to 1"):
        load_seds(tmp_path / "priors.npz")


def test_cds_specific_errors(rng, tmp_path):
    gmm = _coupling_gmm()
    cds = CoupledDS(_seds(rng), gmr_conditioner(gmm, [0], [1, 2, 3]), _seds(rng), Height())
    path = save_cds(tmp_path / "c.npz", cds, gmm)
    header, arrays = read_model(path, {"cds"})
    _write_raw(tmp_path / "nocds.npz", {k: v for k, v in header.items() if k != "cds"}, arrays)
    with pytest.raises(ModelFileError, match="header has no 'cds' table"):
        load_cds(tmp_path / "nocds.npz")
    bad = {**header, "cds": {**header["cds"], "coupling_function": {"type": "telepathy"}}}
    _write_raw(tmp_path / "psi.npz", bad, arrays)
    with pytest.raises(ModelFileError, match="unknown coupling function"):
        load_cds(tmp_path / "psi.npz")
    with pytest.raises(ModelFileError, match="kind 'cds' is not one of \\['seds'\\]"):
        load_seds(path)
    assert zipfile.is_zipfile(path)
    assert set(seds_to_arrays(cds.master, "m")) >= {"m/A", "m/attractor"}


def test_header_problems_are_reported_once_and_precisely(rng, tmp_path):
    header, arrays = _good(rng, tmp_path)
    path = _write_raw(tmp_path / "noheader.npz", None, arrays)
    with pytest.raises(ModelFileError) as caught:
        load_seds(path)
    assert str(caught.value) == f"{path}: missing '{HEADER_KEY}' entry"
    bad = {**header, "arrays": {**header["arrays"], "seds/A": [3, 3]}}
    with pytest.raises(ModelFileError, match="header entry of array 'seds/A' is not a table"):
        load_seds(_write_raw(tmp_path / "spec.npz", bad, arrays))
    with pytest.raises(ValueError, match="reserved header keys \\['kind'\\]"):
        save_seds(tmp_path / "meta.npz", _seds(rng), {"kind": "gmm"})


def _member_offset(path, name):
    """Byte offset of an archive member's data inside the file."""
    with zipfile.ZipFile(path) as archive:
        info = archive.getinfo(name)
    with open(path, "rb") as handle:
        handle.seek(info.header_offset + 26)
        name_length, extra_length = np.frombuffer(handle.read(4), dtype="<u2")
    return info.header_offset + 30 + int(name_length) + int(extra_length), info.file_size


def test_a_flipped_byte_inside_a_member_is_a_model_file_error(rng, tmp_path):
    path = save_gmm(tmp_path / "g.npz", GMMParams(np.ones(1), np.zeros((1, 2)),
                                                  np.eye(2)[None]))
    start, size = _member_offset(path, "gmm/means.npy")
    data = bytearray(path.read_bytes())
    data[start + size - 3] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(ModelFileError, match="damaged model file.*CRC"):
        load_gmm(path)


def test_a_damaged_compressed_member_is_a_model_file_error(tmp_path):
    path = tmp_path / "c.npz"
    header = {"format_version": 1, "kind": "gmm",
              "arrays": {"gmm/means": {"shape": [200, 2], "dtype": "<f8"}}}
    np.savez_compressed(path, **{HEADER_KEY: np.array(json.dumps(header)),
                                 "gmm/means": np.arange(400.0).reshape(200, 2)})
    start, _ = _member_offset(path, "gmm/means.npy")
    data = bytearray(path.read_bytes())
    data[start + 20:start + 40] = b"\xff" * 20
    path.write_bytes(bytes(data))
    with pytest.raises(ModelFileError, match="damaged model file"):
        read_model(path, {"gmm"})


def test_complex_and_text_arrays_are_refused_not_converted(tmp_path):
    for name, array in (("complex", np.ones((1, 2)) + 1j), ("text", np.array([["1", "2"]]))):
        path = tmp_path / f"{name}.npz"
        header = {"format_version": 1, "kind": "gmm",
                  "arrays": {"gmm/means": {"shape": [1, 2], "dtype": array.dtype.str}}}
        np.savez(path, **{HEADER_KEY: np.array(json.dumps(header)), "gmm/means": array})
        with pytest.raises(ModelFileError, match="array 'gmm/means' holds .* values; model "
                                                 "arrays are real numbers"):
            read_model(path, {"gmm"})


@pytest.mark.parametrize("token", ["NaN", "Infinity", "-Infinity"])
def test_non_finite_numbers_in_the_header_are_refused(tmp_path, token):
    path = tmp_path / "h.npz"
    text = ('{"format_version": 1, "kind": "gmm", "arrays": {}, "gate": {"timeout": '
            + token + '}}')
    np.savez(path, **{HEADER_KEY: np.array(text)})
    with pytest.raises(ModelFileError, match=f"{token} is not a finite number"):
        read_model(path, {"gmm"})


def test_a_non_finite_number_is_never_written(tmp_path):
    with pytest.raises(ValueError, match="Out of range float values are not JSON compliant"):
        write_model(tmp_path / "w.npz", "gmm", {}, {"x": float("nan")})
