"""Per-trial checkpoints: everything a trial needs to continue bit-identically, as data only.

A checkpoint ``checkpoints/trial_NNN.npz`` is a NumPy ``.npz`` archive read with
``allow_pickle=False``. It holds the sample memory (``contexts``, ``thetas``, the covariances,
``returns``: float64 arrays; the covariances as their upper triangles, ``covariances_packed``,
when every one is exactly symmetric, as they are unless a proposal's eigenvalues had to be
clipped, else whole, ``covariances``) and ``meta``, the UTF-8 bytes of a JSON object with the
format version, the npss version, the trial, the iteration, the running statistics, the learner's
warm-start state (plain numbers and lists), the bit-generator states of the random streams (plain
dicts of ints), the SHA-256 of the run's ``config.yaml`` and a SHA-256 checksum over all of it
(docs/logs.md#sec-4). Nothing on the load path can run code.

Writing is atomic (a temporary file in the same folder, fsync, ``os.replace``) and keeps the
previous checkpoint as ``trial_NNN.prev.npz``. Reading validates every field against the run's
configuration (shapes, dtypes, finite values, sizes, counters, generator states); when the newest
checkpoint fails, the previous one is used, and when both fail a :class:`CheckpointError` names
the file and the reason.
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import os
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from npss import __version__
from npss.experiment.config import RunConfig
from npss.experiment.trial import STREAMS
from npss.numerics import pack, unpack
from npss.registry import make_learner, make_task

CHECKPOINT_DIR = "checkpoints"
#: Format 3 adds the memory's proposal means (``Samples.means``) as an optional member; format 4
#: stores exactly symmetric covariances packed (12.7 MB instead of 23.1 MB for a checkpoint of
#: the hole task's 3000 samples). Formats 2 and 3 are still read.
FORMAT_VERSION = 4
READABLE_FORMATS = (2, 3, 4)
ARRAYS = ("contexts", "thetas", "covariances", "returns")
OPTIONAL_ARRAYS = ("means",)
#: The member of the covariances in their packed form (format 4; instead of ``covariances``).
PACKED = "covariances_packed"
#: Every member that may hold an array, in the order of the checksum.
MEMBER_ORDER = ("contexts", "thetas", "covariances", PACKED, "returns", "means")
STATS_INT = ("rollouts",)
STATS_FLOAT = ("best_mean_return", "final_eval_return", "final_mean_return", "wall_time")
META_KEYS = frozenset({"format", "npss", "trial", "iteration", "config_sha256", "stats",
                       "learner", "rngs", "checksum"})
_NON_FINITE = {"nan": math.nan, "inf": math.inf, "-inf": -math.inf}
_MAX_META_BYTES = 1 << 20


class CheckpointError(ValueError):
    """A checkpoint cannot be used; the message names the file and the reason (one line)."""


class ConfigChanged(CheckpointError):
    """config.yaml no longer matches the configuration the checkpoints were written with."""


def checkpoint_path(out_dir: Path, trial: int) -> Path:
    """The newest checkpoint of ``trial``."""
    return Path(out_dir) / CHECKPOINT_DIR / f"trial_{trial:03d}.npz"


def previous_path(out_dir: Path, trial: int) -> Path:
    """The previous generation of the checkpoint of ``trial``."""
    return Path(out_dir) / CHECKPOINT_DIR / f"trial_{trial:03d}.prev.npz"


def legacy_checkpoints(out_dir: Path) -> list[Path]:
    """Pickle checkpoints of npss before format 2 (never loaded)."""
    folder = Path(out_dir) / CHECKPOINT_DIR
    return sorted(folder.glob("trial_*.pkl")) if folder.is_dir() else []


def config_digest(config_yaml: str | bytes) -> str:
    """The SHA-256 of the content of a run's config.yaml, as stored in its checkpoints."""
    data = config_yaml.encode("utf-8") if isinstance(config_yaml, str) else config_yaml
    return hashlib.sha256(data).hexdigest()


# -- writing ------------------------------------------------------------------------------------
def _encode_float(value: Any) -> float | str:
    value = float(value)
    if math.isfinite(value):
        return value
    return "nan" if math.isnan(value) else ("inf" if value > 0 else "-inf")


def _plain_learner(state: dict[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in state.items():
        if isinstance(value, list | tuple | np.ndarray):
            out[key] = [_encode_float(v) for v in np.asarray(value, dtype=np.float64).ravel()]
        else:
            out[key] = _encode_float(value)
    return out


def _checksum(meta: dict[str, Any], arrays: dict[str, np.ndarray]) -> str:
    """SHA-256 over the canonical JSON of ``meta`` (without its checksum) and every array's
    name, dtype, shape and bytes."""
    h = hashlib.sha256()
    body = {k: v for k, v in meta.items() if k != "checksum"}
    h.update(json.dumps(body, sort_keys=True, separators=(",", ":"), allow_nan=False).encode())
    for name in (k for k in MEMBER_ORDER if k in arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(f"\0{name}\0{a.dtype.str}\0{list(a.shape)}\0".encode())
        h.update(a)  # its bytes, without the copy of tobytes
    return "sha256:" + h.hexdigest()


def _stored_covariances(arrays: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """``arrays`` with exactly symmetric covariances (n, D, D) replaced by their packed upper
    triangles (n, D (D + 1) / 2), from which ``unpack`` restores them bit for bit; covariances
    that are not exactly symmetric (a proposal whose eigenvalues were clipped) stay whole."""
    covariances = arrays["covariances"]
    if FORMAT_VERSION < 4 or covariances.ndim != 3 or covariances.shape[1] != covariances.shape[2]:
        return arrays
    packed = pack(covariances)
    if not np.array_equal(unpack(packed, covariances.shape[1]), covariances):
        return arrays  # the round trip the reader does, checked (6 ms at n = 3000, D = 30)
    return {**{k: v for k, v in arrays.items() if k != "covariances"}, PACKED: packed}


def save_checkpoint(
    out_dir: Path, trial: int, state: dict[str, Any], config_sha256: str = ""
) -> None:
    """Atomically write ``state`` as the newest checkpoint of ``trial``; the one it replaces
    becomes the previous generation."""
    path = checkpoint_path(out_dir, trial)
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays = _stored_covariances({
        k: np.ascontiguousarray(state["memory"][k], dtype=np.float64)
        for k in (*ARRAYS, *OPTIONAL_ARRAYS) if state["memory"].get(k) is not None})
    stats = state["stats"]
    meta: dict[str, Any] = {
        "format": FORMAT_VERSION, "npss": __version__, "trial": int(state["trial"]),
        "iteration": int(state["iteration"]), "config_sha256": config_sha256,
        "stats": {**{k: int(stats[k]) for k in STATS_INT},
                  **{k: _encode_float(stats[k]) for k in STATS_FLOAT}},
        "learner": _plain_learner(state["learner"]),
        "rngs": {name: _plain_rng(state["rngs"][name]) for name in STREAMS},
    }
    meta["checksum"] = _checksum(meta, arrays)
    text = json.dumps(meta, sort_keys=True, separators=(",", ":"), allow_nan=False).encode()
    tmp = path.with_name(path.name + ".tmp")
    try:
        with open(tmp, "wb") as f:
            np.savez(f, meta=np.frombuffer(text, dtype=np.uint8), **arrays)
            f.flush()
            os.fsync(f.fileno())
    except BaseException:  # e.g. a full disk: no half-written file is left beside the checkpoint
        tmp.unlink(missing_ok=True)
        raise
    if path.exists():
        os.replace(path, previous_path(out_dir, trial))
    os.replace(tmp, path)


def _plain_rng(state: dict[str, Any]) -> dict[str, Any]:
    inner = state["state"]
    return {"bit_generator": str(state["bit_generator"]),
            "state": {"state": int(inner["state"]), "inc": int(inner["inc"])},
            "has_uint32": int(state["has_uint32"]), "uinteger": int(state["uinteger"])}


# -- reading ------------------------------------------------------------------------------------
def load_checkpoint(
    out_dir: Path, trial: int, config: RunConfig, config_sha256: str | None = None
) -> tuple[dict[str, Any] | None, str | None]:
    """The usable checkpoint state of ``trial`` (None if the trial never saved one) and, when the
    newest checkpoint was unusable and the previous one is used, one line saying so.

    Raises :class:`CheckpointError` when no generation is usable (naming the file and the reason)
    and :class:`ConfigChanged` when config.yaml differs from the one the checkpoint was written
    with. Reading changes nothing on disk.
    """
    newest, previous = checkpoint_path(out_dir, trial), previous_path(out_dir, trial)
    if not newest.exists() and not previous.exists():
        return None, None
    problems: list[str] = []
    for path in (newest, previous):
        if not path.exists():
            problems.append(f"{path} is missing")
            continue
        try:
            state = read_checkpoint(path, trial, config, config_sha256)
        except ConfigChanged:
            raise
        except CheckpointError as error:
            problems.append(str(error))
            continue
        note = None
        if path == previous and newest.exists():
            note = (f"{problems[0]}; trial {trial} continues from the previous checkpoint "
                    f"{previous.name} (iteration {state['iteration']})")
        return state, note
    raise CheckpointError(
        f"no usable checkpoint for trial {trial}: {problems[0]}; {problems[1]}. Restore the "
        "checkpoints folder from a copy, or start the run afresh in a new folder")


def read_checkpoint(
    path: Path, trial: int, config: RunConfig, config_sha256: str | None = None
) -> dict[str, Any]:
    """Read and validate one checkpoint file against ``config`` (CheckpointError if unusable)."""
    path = Path(path)
    config = config.resolved()
    task = make_task(config.task, **config.task_options)
    d, dc = task.param_dim, task.context_dim
    keep = config.schedule.keep
    limit = 2 * keep * (dc + d + d * d + 1) * 8 + 2 * _MAX_META_BYTES + 65536

    def bad(reason: str) -> CheckpointError:
        return CheckpointError(f"{path}: {reason}")

    try:
        size = path.stat().st_size
        if size > limit:
            raise bad(f"{size} bytes, larger than any checkpoint of this run")
        data = path.read_bytes()
    except OSError as error:
        raise bad(f"cannot be read ({error.strerror or error})") from None
    members = {name + ".npy" for name in ("meta", *ARRAYS) if name != "covariances"}
    optional = {name + ".npy" for name in OPTIONAL_ARRAYS}
    covariances = {"covariances.npy", PACKED + ".npy"}
    try:
        with zipfile.ZipFile(io.BytesIO(data)) as archive:
            infos = archive.infolist()
        names = {info.filename for info in infos}
        if not (members <= names <= members | optional | covariances
                and len(names & covariances) == 1):
            raise bad(f"not an npss checkpoint (members {sorted(names)})")
        if any(info.file_size > limit for info in infos):
            raise bad("a member is larger than any checkpoint of this run")
        with np.load(io.BytesIO(data), allow_pickle=False) as archive:
            loaded = {name.removesuffix(".npy"): archive[name.removesuffix(".npy")]
                      for name in sorted(names)}
    except CheckpointError:
        raise
    except Exception as error:  # noqa: BLE001 - any damage of hostile bytes is one message
        raise bad(f"damaged or not an npss checkpoint ({type(error).__name__}: "
                  f"{_first_line(error)})") from None
    meta = _read_meta(loaded.pop("meta"), bad)
    arrays = loaded
    if meta.get("format") not in READABLE_FORMATS:
        raise bad(f"checkpoint format {meta.get('format')!r} (npss {meta.get('npss')!r}) is not "
                  f"format {FORMAT_VERSION} of this npss {__version__}; continue the run with "
                  "the npss that wrote it, or start it afresh in a new folder")
    if set(meta) != META_KEYS:
        raise bad(f"unexpected fields {sorted(set(meta) ^ META_KEYS)}")
    if PACKED in arrays and meta["format"] < 4:
        raise bad(f"{PACKED} in a checkpoint of format {meta['format']} (from format 4 on)")
    for name, a in arrays.items():
        if a.dtype != np.float64:
            raise bad(f"{name} has dtype {a.dtype}, expected float64")
    if meta["checksum"] != _checksum(meta, arrays):
        raise bad("checksum mismatch (the file is damaged)")
    if config_sha256 is not None and meta["config_sha256"] != config_sha256:
        raise ConfigChanged(
            f"{path.parent.parent / 'config.yaml'} differs from the configuration the "
            "checkpoints were written with (edited by hand?); restore it, or start the run "
            "afresh in a new folder")
    return _validated(meta, arrays, trial, config, task, bad)


def _first_line(error: BaseException) -> str:
    text = str(error).strip()
    return text.splitlines()[0][:200] if text else ""


def _read_meta(raw: np.ndarray, bad: Any) -> dict[str, Any]:
    if raw.dtype != np.uint8 or raw.ndim != 1 or raw.size > _MAX_META_BYTES:
        raise bad("the meta record is not a JSON byte string")

    def no_constants(name: str) -> Any:
        raise ValueError(f"{name} is not allowed")

    try:
        meta = json.loads(raw.tobytes().decode("utf-8"), parse_constant=no_constants)
    except (UnicodeDecodeError, ValueError, RecursionError) as error:
        raise bad(f"the meta record is not valid JSON ({_first_line(error)})") from None
    if not isinstance(meta, dict):
        raise bad("the meta record is not a JSON object")
    return meta


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _number(value: Any, name: str, bad: Any, *, finite: bool = True) -> float:
    if isinstance(value, str) and not finite and value in _NON_FINITE:
        return _NON_FINITE[value]
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise bad(f"{name} is {value!r}, expected a number")
    value = float(value)
    if finite and not math.isfinite(value):
        raise bad(f"{name} is {value!r}, expected a finite number")
    return value


def _validated(
    meta: dict[str, Any], arrays: dict[str, np.ndarray], trial: int, config: RunConfig,
    task: Any, bad: Any,
) -> dict[str, Any]:
    schedule = config.schedule
    if meta["trial"] != trial or not _is_int(meta["trial"]):
        raise bad(f"holds trial {meta['trial']!r}, expected {trial}")
    iteration = meta["iteration"]
    if not _is_int(iteration) or not 0 <= iteration <= schedule.iterations:
        raise bad(f"iteration {iteration!r} is outside [0, {schedule.iterations}]")
    episodes = schedule.initial + iteration * schedule.per_iteration
    # -- statistics
    stats_in = meta["stats"]
    if not isinstance(stats_in, dict) or set(stats_in) != {*STATS_INT, *STATS_FLOAT}:
        raise bad("stats do not have the expected fields")
    rollouts = stats_in["rollouts"]
    if not _is_int(rollouts) or not 0 <= rollouts <= episodes:
        raise bad(f"stats.rollouts {rollouts!r} is outside [0, {episodes}]")
    stats: dict[str, Any] = {"rollouts": rollouts}
    for key in STATS_FLOAT:
        stats[key] = _number(stats_in[key], f"stats.{key}", bad, finite=key == "wall_time")
    if stats["wall_time"] < 0:
        raise bad("stats.wall_time is negative")
    # -- sample memory
    d, dc = task.param_dim, task.context_dim
    n = arrays["returns"].shape[0] if arrays["returns"].ndim == 1 else -1
    if PACKED in arrays:
        packed = arrays.pop(PACKED)
        size = d * (d + 1) // 2
        if packed.shape != (n, size):
            raise bad(f"{PACKED} has shape {packed.shape}, expected {(n, size)}")
        arrays["covariances"] = unpack(packed, d)
    expected = {"contexts": (n, dc), "thetas": (n, d), "covariances": (n, d, d),
                "returns": (n,)}
    if "means" in arrays:
        expected["means"] = (n, d)
    for name, shape in expected.items():
        if arrays[name].shape != shape:
            raise bad(f"{name} has shape {arrays[name].shape}, expected {shape}")
        if not np.isfinite(arrays[name]).all():
            raise bad(f"{name} contains NaN or infinite values")
    if not 0 <= n <= min(schedule.keep, episodes):
        raise bad(f"the memory holds {n} samples, more than {min(schedule.keep, episodes)}")
    # -- learner warm starts: the keys and sizes of a fresh learner's state
    template = make_learner(config.learner, task, **config.learner_options).state_dict()
    learner_in = meta["learner"]
    if not isinstance(learner_in, dict) or set(learner_in) != set(template):
        raise bad(f"the learner state does not have the fields {sorted(template)}")
    learner: dict[str, Any] = {}
    for key, like in template.items():
        value = learner_in[key]
        if isinstance(like, list | tuple | np.ndarray):
            if not isinstance(value, list) or len(value) != len(like):
                raise bad(f"learner.{key} is not a list of {len(like)} numbers")
            learner[key] = [_number(v, f"learner.{key}", bad) for v in value]
        else:
            learner[key] = _number(value, f"learner.{key}", bad)
    # -- random generators
    rngs_in = meta["rngs"]
    if not isinstance(rngs_in, dict) or set(rngs_in) != set(STREAMS):
        raise bad(f"rngs do not have the streams {list(STREAMS)}")
    rngs = {name: _rng_state(rngs_in[name], name, bad) for name in STREAMS}
    if not isinstance(meta["config_sha256"], str):
        raise bad("config_sha256 is not a string")
    return {"trial": trial, "iteration": iteration, "stats": stats,
            "memory": {name: arrays[name] for name in expected}, "learner": learner,
            "rngs": rngs}


def _rng_state(value: Any, name: str, bad: Any) -> dict[str, Any]:
    where = f"rngs.{name}"
    if not isinstance(value, dict) or set(value) != {"bit_generator", "state", "has_uint32",
                                                     "uinteger"}:
        raise bad(f"{where} is not a PCG64 state")
    if value["bit_generator"] != "PCG64":
        raise bad(f"{where} is a {value['bit_generator']!r} state, expected PCG64")
    inner = value["state"]
    if not isinstance(inner, dict) or set(inner) != {"state", "inc"}:
        raise bad(f"{where}.state does not have the fields state and inc")
    for key in ("state", "inc"):
        if not _is_int(inner[key]) or not 0 <= inner[key] < 2**128:
            raise bad(f"{where}.state.{key} is not a 128-bit unsigned integer")
    if inner["inc"] % 2 != 1:
        raise bad(f"{where}.state.inc is even (PCG64 increments are odd)")
    if value["has_uint32"] not in (0, 1) or not _is_int(value["has_uint32"]):
        raise bad(f"{where}.has_uint32 is not 0 or 1")
    if not _is_int(value["uinteger"]) or not 0 <= value["uinteger"] < 2**32:
        raise bad(f"{where}.uinteger is not a 32-bit unsigned integer")
    try:  # the one authority on a valid state: a generator that accepts it
        np.random.PCG64().state = value
    except (TypeError, ValueError, OverflowError) as error:
        raise bad(f"{where} is rejected by PCG64 ({_first_line(error)})") from None
    return {"bit_generator": "PCG64", "state": dict(inner), "has_uint32": value["has_uint32"],
            "uinteger": value["uinteger"]}


__all__ = ["CHECKPOINT_DIR", "FORMAT_VERSION", "CheckpointError", "ConfigChanged",
           "checkpoint_path", "config_digest", "legacy_checkpoints", "load_checkpoint",
           "previous_path", "read_checkpoint", "save_checkpoint"]
