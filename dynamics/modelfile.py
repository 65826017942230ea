"""Model files: ``.npz`` arrays plus a versioned JSON header; data only, never pickles.

Layout of a file: a NumPy ``.npz`` archive whose entry ``__header__`` is a 0-d unicode array
holding a JSON object ``{"format_version": 1, "kind": ..., "arrays": {name: {"shape": [...]}},
...}`` and whose other entries are float64 (or int64) arrays. Loading uses
``allow_pickle=False``, checks the version, the ``kind`` against the caller's allow-list and every
array against the header, then rebuilds the frozen parameter records, whose own validation
(shapes, SPD covariances, priors, SEDS stability) runs again. Anything wrong raises
:class:`~dynamics.errors.ModelFileError` naming the file and the reason.

Typed helpers (``gmm_to_arrays`` / ``gmm_from_arrays`` and friends) turn records into named arrays
under a prefix so that composite files (the model bundle) are assembled from the same pieces.
"""

from __future__ import annotations

import json
import zipfile
import zlib
from pathlib import Path

import numpy as np

from .cds import CoupledDS, Height, Proximity, ProximityHeight
from .errors import ModelFileError, MotorResonanceError
from .gmm import GMMParams
from .gmr import gmr_conditioner
from .seds import SEDSParams

__all__ = [
    "FORMAT_VERSION",
    "write_model",
    "read_model",
    "gmm_to_arrays",
    "gmm_from_arrays",
    "seds_to_arrays",
    "seds_from_arrays",
    "coupling_function_to_json",
    "coupling_function_from_json",
    "save_gmm",
    "load_gmm",
    "save_seds",
    "load_seds",
    "save_cds",
    "load_cds",
]

FORMAT_VERSION = 1
HEADER_KEY = "__header__"
#: How a saved :class:`~dynamics.cds.ProximityHeight` reads the height (earlier files read it
#: in the world frame and are refused).
PROXIMITY_HEIGHT_FRAME = "above the center"


def write_model(path, kind: str, arrays: dict, meta: dict | None = None) -> Path:
    """Write ``arrays`` (name -> ndarray) and a JSON header to ``path`` (an ``.npz`` file).

    ``meta`` (JSON-serialisable: hyperparameters, provenance, ...) is merged into the header.
    The file is written exactly at ``path``; returns it as a :class:`~pathlib.Path`.
    """
    path = Path(path)
    clean = {}
    for name, value in arrays.items():
        array = np.asarray(value)
        if array.dtype.kind not in "fiu" or name == HEADER_KEY:
            raise ValueError(f"array {name!r}: only numeric arrays can be saved")
        clean[name] = array
    reserved = {"format_version", "kind", "arrays"} & set(meta or {})
    if reserved:
        raise ValueError(f"meta may not set the reserved header keys {sorted(reserved)}")
    header = {**(meta or {}), "format_version": FORMAT_VERSION, "kind": kind,
              "arrays": {name: {"shape": list(a.shape), "dtype": a.dtype.str}
                         for name, a in clean.items()}}
    path.parent.mkdir(parents=True, exist_ok=True)
    # Strict JSON: NaN and Infinity are not JSON, and no number in a model may be non-finite.
    text = json.dumps(header, sort_keys=True, allow_nan=False)
    with path.open("wb") as stream:
        np.savez(stream, **{HEADER_KEY: np.array(text)}, **clean)
    return path


def _refuse_non_finite(token: str):
    raise ValueError(f"{token} is not a finite number; every number in a model file must be "
                     "(a file from an earlier motor-resonance: retrain it)")


#: How the files :func:`read_model` is given begin: a zip archive (an ``.npz``; an empty one
#: too), a bare ``.npy`` array, a pickle (protocol 2 and later begin with 0x80).
_ZIP_MAGIC = (b"PK\x03\x04", b"PK\x05\x06")
_NPY_MAGIC = b"\x93NUMPY"
_PICKLE_MAGIC = b"\x80"


def _check_magic(path: Path) -> None:
    """Refuse, from its first bytes, a file that is not a zip archive, naming what it is.

    Nothing of it is unpickled or parsed (``np.load`` calls anything that is not zip or
    ``.npy`` "pickled data", random bytes included)."""
    with path.open("rb") as stream:
        head = stream.read(8)
    if head.startswith(_ZIP_MAGIC):
        return
    if not head:
        raise ModelFileError(path, "not a model file (.npz): the file is empty")
    if head.startswith(_NPY_MAGIC):
        raise ModelFileError(path, "not a model file: a bare .npy array, expected .npz")
    if head.startswith(_PICKLE_MAGIC) and len(head) > 1 and 2 <= head[1] <= 5:
        raise ModelFileError(path, "not a model file (.npz): a Python pickle, refused unread "
                                   "(a pickle can run code; model files hold arrays only)")
    raise ModelFileError(path, f"not a model file (.npz): unrecognised content (begins with "
                               f"{head[:4].hex(' ')}; an .npz is a zip archive)")


def read_model(path, kinds) -> tuple[dict, dict]:
    """Read and check a model file; returns ``(header, arrays)``.

    Parameters
    ----------
    path : str or Path
    kinds : collection of str
        The kinds the caller can handle; any other kind is refused.
    """
    path = Path(path)
    if path.is_dir():
        raise ModelFileError(path, "is a folder, not a model file")
    if not path.is_file():
        raise ModelFileError(path, "no such model file")
    _check_magic(path)
    try:
        archive = np.load(path, allow_pickle=False)
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as error:
        raise ModelFileError(path, f"not a model file (.npz): a damaged or truncated archive "
                                   f"({error})") from None
    if not isinstance(archive, np.lib.npyio.NpzFile):
        raise ModelFileError(path, "not a model file: a bare .npy array, expected .npz")
    with archive:
        # A damaged member shows only when it is read: a bad CRC (BadZipFile), a broken deflate
        # stream (zlib.error), a truncated member (EOFError, OSError).
        try:
            if HEADER_KEY not in archive.files:
                raise ModelFileError(path, f"missing '{HEADER_KEY}' entry")
            try:
                header = json.loads(str(archive[HEADER_KEY][()]),
                                    parse_constant=_refuse_non_finite)
            except (ValueError, TypeError) as error:
                raise ModelFileError(path, f"header is not valid JSON ({error})") from None
            if not isinstance(header, dict):
                raise ModelFileError(path, "header is not a JSON object")
            version = header.get("format_version")
            if version != FORMAT_VERSION:
                raise ModelFileError(path, f"unsupported format_version {version!r} "
                                           f"(this version reads {FORMAT_VERSION})")
            kind = header.get("kind")
            if kind not in kinds:
                raise ModelFileError(path, f"kind {kind!r} is not one of {sorted(kinds)}")
            listed = header.get("arrays")
            if not isinstance(listed, dict):
                raise ModelFileError(path, "header has no 'arrays' table")
            arrays = {}
            for name, spec in listed.items():
                if not isinstance(spec, dict):
                    raise ModelFileError(path, f"header entry of array '{name}' is not a table")
                if name not in archive.files:
                    raise ModelFileError(path, f"array '{name}' is listed but missing")
                array = archive[name]
                if array.dtype.kind not in "fiu":
                    raise ModelFileError(path, f"array '{name}' holds {array.dtype} values; "
                                               "model arrays are real numbers")
                if list(array.shape) != list(spec.get("shape", [])):
                    raise ModelFileError(path, f"array '{name}' has shape {list(array.shape)}, "
                                               f"header says {spec.get('shape')}")
                if array.dtype.kind == "f" and not np.all(np.isfinite(array)):
                    raise ModelFileError(path, f"array '{name}' has non-finite values")
                arrays[name] = array
        except ModelFileError:
            raise
        except ValueError as error:
            # allow_pickle=False refuses object arrays with a ValueError.
            raise ModelFileError(path, f"unreadable entry ({error})") from None
        except (zipfile.BadZipFile, zlib.error, EOFError, OSError) as error:
            raise ModelFileError(path, f"damaged model file ({error})") from None
    return header, arrays


def _take(arrays: dict, name: str, path) -> np.ndarray:
    if name not in arrays:
        raise ModelFileError(path, f"array '{name}' is missing")
    return arrays[name]


def _rebuild(path, what: str, build):
    """Run a record constructor; turn its validation errors into ModelFileError."""
    try:
        return build()
    except ModelFileError:
        raise
    except (MotorResonanceError, ValueError, TypeError, IndexError) as error:
        raise ModelFileError(path, f"invalid {what}: {error}") from None


def gmm_to_arrays(params: GMMParams, prefix: str) -> dict:
    """``{prefix/priors, prefix/means, prefix/covariances}``."""
    return {f"{prefix}/priors": params.priors, f"{prefix}/means": params.means,
            f"{prefix}/covariances": params.covariances}


def gmm_from_arrays(arrays: dict, prefix: str, path="<memory>") -> GMMParams:
    return _rebuild(path, f"GMM '{prefix}'", lambda: GMMParams(
        _take(arrays, f"{prefix}/priors", path), _take(arrays, f"{prefix}/means", path),
        _take(arrays, f"{prefix}/covariances", path)))


_SEDS_FIELDS = ("priors", "means", "covariances", "A", "velocity_covariances", "attractor")


def seds_to_arrays(params: SEDSParams, prefix: str) -> dict:
    """Every field of a :class:`SEDSParams` under ``prefix/``."""
    return {f"{prefix}/{name}": getattr(params, name) for name in _SEDS_FIELDS}


def seds_from_arrays(arrays: dict, prefix: str, path="<memory>") -> SEDSParams:
    return _rebuild(path, f"SEDS model '{prefix}'", lambda: SEDSParams(
        **{name: _take(arrays, f"{prefix}/{name}", path) for name in _SEDS_FIELDS}))


def coupling_function_to_json(psi) -> dict:
    """JSON description of the paper's coupling functions; other callables cannot be saved."""
    if isinstance(psi, Proximity):
        return {"type": "proximity", "center": psi.center.tolist(), "dims": list(psi.dims)}
    if isinstance(psi, Height):
        return {"type": "height", "dim": psi.dim}
    if isinstance(psi, ProximityHeight):
        return {"type": "proximity_height", "center": psi.center.tolist(),
                "height": PROXIMITY_HEIGHT_FRAME}
    raise ValueError(f"cannot save coupling function {psi!r}: only Proximity, Height and "
                     "ProximityHeight are serialisable")


def coupling_function_from_json(spec, path="<memory>"):
    if not isinstance(spec, dict) or spec.get("type") not in ("proximity", "height",
                                                               "proximity_height"):
        raise ModelFileError(path, f"unknown coupling function {spec!r}")
    try:
        if spec["type"] == "proximity":
            return Proximity(np.asarray(spec["center"], dtype=float), tuple(spec["dims"]))
        if spec["type"] == "proximity_height":
            if spec.get("height") != PROXIMITY_HEIGHT_FRAME:
                raise ModelFileError(path, "its proximity-height coupling reads the height in "
                                           "the world frame, from an earlier motor-resonance: "
                                           "retrain it")
            return ProximityHeight(spec["center"])
        return Height(int(spec["dim"]))
    except (KeyError, TypeError, ValueError) as error:
        raise ModelFileError(path, f"malformed coupling function {spec!r} ({error})") from None


def save_gmm(path, params: GMMParams, meta: dict | None = None) -> Path:
    """Save a GMM (kind ``"gmm"``)."""
    return write_model(path, "gmm", gmm_to_arrays(params, "gmm"), meta)


def load_gmm(path) -> GMMParams:
    _, arrays = read_model(path, {"gmm"})
    return gmm_from_arrays(arrays, "gmm", path)


def save_seds(path, params: SEDSParams, meta: dict | None = None) -> Path:
    """Save a SEDS model (kind ``"seds"``); ``meta`` holds hyperparameters and provenance."""
    return write_model(path, "seds", seds_to_arrays(params, "seds"), meta)


def load_seds(path) -> SEDSParams:
    _, arrays = read_model(path, {"seds"})
    return seds_from_arrays(arrays, "seds", path)


def save_cds(path, cds: CoupledDS, coupling_gmm: GMMParams, meta: dict | None = None) -> Path:
    """Save a coupled DS (kind ``"cds"``) with the joint coupling GMM it was conditioned from."""
    arrays = {**seds_to_arrays(cds.master, "master"), **seds_to_arrays(cds.slave, "slave"),
              **gmm_to_arrays(coupling_gmm, "coupling"),
              "coupling/in_idx": cds.coupling.in_idx.astype(np.int64),
              "coupling/out_idx": cds.coupling.out_idx.astype(np.int64)}
    cds_meta = {"alpha": float(cds.alpha), "beta": float(cds.beta),
                "coupling_function": coupling_function_to_json(cds.psi)}
    return write_model(path, "cds", arrays, {**(meta or {}), "cds": cds_meta})


def load_cds(path) -> tuple[CoupledDS, GMMParams]:
    """Load a coupled DS; returns it and its joint coupling GMM."""
    header, arrays = read_model(path, {"cds"})
    spec = header.get("cds")
    if not isinstance(spec, dict):
        raise ModelFileError(path, "header has no 'cds' table")
    master = seds_from_arrays(arrays, "master", path)
    slave = seds_from_arrays(arrays, "slave", path)
    coupling_gmm = gmm_from_arrays(arrays, "coupling", path)
    psi = coupling_function_from_json(spec.get("coupling_function"), path)

    def build():
        cond = gmr_conditioner(coupling_gmm, _take(arrays, "coupling/in_idx", path),
                               _take(arrays, "coupling/out_idx", path))
        return CoupledDS(master, cond, slave, psi, float(spec["alpha"]), float(spec["beta"]))

    try:
        return _rebuild(path, "coupled DS", build), coupling_gmm
    except KeyError as error:
        raise ModelFileError(path, f"'cds' table lacks {error}") from None
