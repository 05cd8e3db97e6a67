"""Checkpoints: the trainer's orbax CheckpointManager directories and exported planners.

Two layouts are understood by :func:`load_params`:

- a **training directory** written by ``mrrd_jax.train``: ``<dir>/config.json`` plus orbax
  step folders ``<dir>/checkpoints/<step>/{state,history}``; the EMA weights of the latest step
  are loaded;
- an **exported planner** (what ships in ``mrrd_jax/assets/model``): ``<dir>/config.json``,
  ``<dir>/params/`` (an orbax PyTree checkpoint of the EMA weights) and ``model_card.json``.

Every failure names the path and the problem: missing files, unreadable JSON, a config that
does not describe the stored weights (shape mismatch), or unreadable array data.

**Manifest.** :func:`export_params` also writes ``MANIFEST.sha256.json`` (see
:func:`write_manifest`): the sha256 and size of every other file of the exported directory.
:func:`load_params` checks it first, when it is there, so a damaged or edited copy (a truncated,
deleted or changed file, even one orbax would read without complaint) is one
:class:`CheckpointError` naming the file. Directories without a manifest (exports of earlier
versions, training directories) load as before, without that check; files the manifest does not
list are ignored. To load a deliberately edited export, export again or delete its manifest.

**No stray tracebacks.** Orbax restores through ``asyncio.gather`` on an event loop of its own,
which it closes as soon as the first array read fails; the reads still in flight then finish on
the closed loop and tensorstore prints a ``RuntimeError: Event loop is closed`` traceback for
each (a race: none to hundreds). So before orbax sees an OCDBT store, :func:`check_array_store`
opens and reads every array in it with blocking tensorstore calls (no asyncio), and damage
becomes one clear error before any parallel read starts.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import jax
import numpy as np
import orbax.checkpoint as ocp
import tensorstore as ts

from mrrd_jax.config import ConfigError, TrainConfig, TrainedModelConfig
from mrrd_jax.model import abstract_params
from mrrd_jax.train_state import TrainState, init_state

CONFIG_FILE = "config.json"
CHECKPOINT_DIR = "checkpoints"
CARD_FILE = "model_card.json"
PARAMS_DIR = "params"
MANIFEST_FILE = "MANIFEST.sha256.json"
MANIFEST_FORMAT = 1


class CheckpointError(RuntimeError):
    """A checkpoint cannot be read, or does not match the configuration."""


def read_config(path: str | Path) -> TrainedModelConfig:
    path = Path(path)
    cfg_file = path / CONFIG_FILE
    if not path.exists():
        raise CheckpointError(f"checkpoint directory {path} does not exist")
    if not cfg_file.is_file():
        raise CheckpointError(f"{path}: no {CONFIG_FILE}; not a mrrd_jax checkpoint directory")
    try:
        return TrainedModelConfig.from_json(cfg_file.read_text(), where=str(cfg_file))
    except ConfigError as exc:
        raise CheckpointError(f"{cfg_file}: invalid config ({exc})") from exc


def write_config(path: str | Path, cfg: TrainedModelConfig) -> None:
    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    (path / CONFIG_FILE).write_text(cfg.to_json())


def _shape_mismatches(expected: Any, found: Any) -> list[str]:
    exp = {jax.tree_util.keystr(k): v.shape for k, v in jax.tree_util.tree_flatten_with_path(expected)[0]}
    got = {jax.tree_util.keystr(k): np.shape(v) for k, v in jax.tree_util.tree_flatten_with_path(found)[0]}
    problems = []
    for name in sorted(set(exp) | set(got)):
        if name not in got:
            problems.append(f"missing {name}")
        elif name not in exp:
            problems.append(f"unexpected {name}")
        elif tuple(exp[name]) != tuple(got[name]):
            problems.append(f"{name}: expected shape {tuple(exp[name])}, found {tuple(got[name])}")
    return problems


def _first_few(problems: list[str], n: int = 5) -> str:
    return "; ".join(problems[:n]) + (f"; ... ({len(problems)} in all)" if len(problems) > n else "")


def check_params_match(cfg: TrainedModelConfig, params: Any, where: str) -> None:
    problems = _shape_mismatches(abstract_params(cfg), params)
    if problems:
        shown = _first_few(problems)
        raise CheckpointError(f"{where}: weights do not match the config's model ({shown})")


# ---------------------------------------------------------------------------------------
# manifest of an exported directory
# ---------------------------------------------------------------------------------------


def _sha256(file: Path) -> str:
    h = hashlib.sha256()
    with open(file, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _manifest_files(path: Path) -> list[str]:
    return sorted(f.relative_to(path).as_posix() for f in path.rglob("*") if f.is_file() and f.name != MANIFEST_FILE)


def write_manifest(path: str | Path) -> Path:
    """Write ``<path>/MANIFEST.sha256.json``: sha256 and size of every other file under ``path``.

    Format: ``{"format": 1, "algorithm": "sha256", "files": {"<relative posix path>":
    {"sha256": "<hex>", "size": <bytes>}, ...}}`` (sorted keys, so a rewrite of unchanged files
    is byte-identical). Called by :func:`export_params` and by the helpers that add files to an
    export (``workflows.copy_training_record``, the model-card writers).
    """
    path = Path(path)
    files = {rel: {"sha256": _sha256(path / rel), "size": (path / rel).stat().st_size} for rel in _manifest_files(path)}
    out = path / MANIFEST_FILE
    out.write_text(json.dumps({"format": MANIFEST_FORMAT, "algorithm": "sha256", "files": files}, indent=2, sort_keys=True) + "\n")
    return out


def refresh_manifest(path: str | Path) -> bool:
    """Rewrite the manifest of ``path`` if it has one (after adding files to an export); True if so."""
    if (Path(path) / MANIFEST_FILE).is_file():
        write_manifest(path)
        return True
    return False


def verify_manifest(path: str | Path) -> bool:
    """Check ``path`` against its manifest: False if it has none, True if every listed file matches.

    Raises CheckpointError naming each listed file that is missing or whose size or sha256
    differs (sizes first, so a truncated file costs no hashing). Unlisted files are ignored.
    """
    path = Path(path)
    mfile = path / MANIFEST_FILE
    if not mfile.is_file():
        return False
    try:
        data = json.loads(mfile.read_text())
        if data.get("format") != MANIFEST_FORMAT or data.get("algorithm") != "sha256":
            raise ValueError(f"unknown format {data.get('format')!r} / algorithm {data.get('algorithm')!r}")
        listed = {str(rel): (str(e["sha256"]), int(e["size"])) for rel, e in data["files"].items()}
    except (OSError, ValueError, TypeError, KeyError, AttributeError) as exc:
        raise CheckpointError(f"{mfile}: unreadable manifest ({type(exc).__name__}: {exc})") from exc
    problems = []
    for rel, (digest, size) in sorted(listed.items()):
        f = path / rel
        if not f.is_file():
            problems.append(f"{rel} is missing")
        elif f.stat().st_size != size:
            problems.append(f"{rel} has {f.stat().st_size} bytes, expected {size}")
        elif _sha256(f) != digest:
            problems.append(f"{rel} differs (sha256)")
    if problems:
        shown = _first_few(problems)
        raise CheckpointError(
            f"{path}: files differ from {MANIFEST_FILE} ({shown}); a damaged copy: reinstall or export it again "
            f"(to load deliberately edited files, delete {mfile})"
        )
    return True


# ---------------------------------------------------------------------------------------
# export and restore
# ---------------------------------------------------------------------------------------


def export_params(path: str | Path, params: Any, cfg: TrainedModelConfig, card: dict | None = None) -> Path:
    """Write an exported planner directory (config, EMA weights, optional model card, manifest)."""
    path = Path(path).resolve()
    check_params_match(cfg, params, str(path))
    write_config(path, cfg)
    write_weights(path, params, card)
    return path


def write_weights(path: str | Path, params: Any, card: dict | None = None) -> None:
    """``path/params/`` (an orbax PyTree checkpoint of ``params``, replacing an earlier one), the
    optional ``model_card.json``, then the manifest: what every exported directory holds beside its
    config."""
    path = Path(path)
    target = path / PARAMS_DIR
    if target.exists():
        import shutil

        shutil.rmtree(target)
    with ocp.StandardCheckpointer() as ckptr:
        ckptr.save(target, jax.tree.map(np.asarray, params))
        ckptr.wait_until_finished()
    if card is not None:
        (path / CARD_FILE).write_text(json.dumps(card, indent=2, sort_keys=True))
    write_manifest(path)


def check_array_store(item_dir: str | Path) -> dict[str, tuple[int, ...]]:
    """Open and read every array of the orbax OCDBT store ``item_dir``; {array name: shape}.

    Blocking tensorstore calls only (no asyncio), every started read waited for, so a damaged
    store raises one error (naming the first unreadable array and tensorstore's reason, with the
    store or data file) instead of failing inside orbax's parallel restore (see the module
    docstring). A directory that is not an OCDBT store is left to orbax ({} returned). Cost: one
    extra read of the arrays (~20 ms for the bundled ~1.7 MB of weights).
    """
    item_dir = Path(item_dir)
    if not (item_dir / "manifest.ocdbt").is_file():
        meta = item_dir / "_METADATA"
        if meta.is_file():
            try:
                use_ocdbt = json.loads(meta.read_text()).get("use_ocdbt", False)
            except (ValueError, AttributeError):
                use_ocdbt = False  # orbax reports the unreadable metadata
            if use_ocdbt:
                raise ValueError(f"{item_dir / 'manifest.ocdbt'} is missing (the index of the array data)")
        return {}
    ctx = ts.Context()
    base = {"driver": "ocdbt", "base": {"driver": "file", "path": str(item_dir) + "/"}}
    keys = ts.KvStore.open(base, context=ctx).result().list().result()
    drivers = {b"/.zarray": "zarr", b"/zarr.json": "zarr3"}
    arrays = sorted((k[: -len(end)].decode(), drv) for k in keys for end, drv in drivers.items() if k.endswith(end))
    shapes, errors = {}, []
    opened = [(name, ts.open({"driver": drv, "kvstore": {**base, "path": name + "/"}}, open=True, context=ctx)) for name, drv in arrays]
    reads = []
    for name, fut in opened:
        try:
            store = fut.result()
            shapes[name] = tuple(store.shape)
            reads.append((name, store.read()))
        except Exception as exc:  # noqa: BLE001 - tensorstore raises ValueError / OSError variants
            errors.append(f"{name}: {exc}")
    for name, fut in reads:
        try:
            fut.result()
        except Exception as exc:  # noqa: BLE001
            errors.append(f"{name}: {exc}")
    if errors:
        more = f" (and {len(errors) - 1} more unreadable arrays)" if len(errors) > 1 else ""
        raise ValueError(f"unreadable array {errors[0]}{more}")
    return shapes


def _restore_pytree(item_dir: Path, target: Any, where: str) -> Any:
    try:
        check_array_store(item_dir)
        with ocp.Checkpointer(ocp.StandardCheckpointHandler()) as ckptr:  # synchronous; closed on every path
            return ckptr.restore(item_dir, args=ocp.args.StandardRestore(target))
    except Exception as exc:  # orbax raises many types; report them under one name
        raise CheckpointError(f"{where}: cannot restore weights from {item_dir} ({type(exc).__name__}: {exc})") from exc


def load_params(path: str | Path) -> tuple[TrainedModelConfig, Any]:
    """Load (config, EMA params) from an exported planner or a training directory."""
    path = Path(path).resolve()
    if not path.exists():
        raise CheckpointError(f"checkpoint directory {path} does not exist")
    verify_manifest(path)
    cfg = read_config(path)
    try:
        target = abstract_params(cfg)
    except Exception as exc:  # e.g. groups not dividing the channels, a string where an int belongs
        raise CheckpointError(
            f"{path / CONFIG_FILE}: the model config cannot build a model ({type(exc).__name__}: {exc})"
        ) from exc
    if (path / PARAMS_DIR).is_dir():
        params = _restore_pytree(path / PARAMS_DIR, target, str(path))
    else:
        params = restore_ema_params(path, cfg)
    check_params_match(cfg, params, str(path))
    leaves = jax.tree.leaves(params)
    if not all(np.all(np.isfinite(np.asarray(x))) for x in leaves):
        raise CheckpointError(f"{path}: weights contain NaN or infinite values")
    return cfg, params


def checkpoint_manager(out_dir: Path, tc: TrainConfig) -> ocp.CheckpointManager:
    """The orbax manager of a training directory's ``checkpoints/`` (created if missing)."""
    return ocp.CheckpointManager(
        out_dir / CHECKPOINT_DIR,
        options=ocp.CheckpointManagerOptions(max_to_keep=tc.max_to_keep, create=True),
    )


def save_training_state(mngr: ocp.CheckpointManager, state: TrainState, history: list) -> None:
    """Save the training state and loss history at its step (a no-op if that step is saved)."""
    step = int(state.step)
    if mngr.latest_step() == step:
        return
    mngr.save(
        step,
        args=ocp.args.Composite(state=ocp.args.StandardSave(state), history=ocp.args.JsonSave(history)),
    )
    mngr.wait_until_finished()


def restore_training_state(mngr: ocp.CheckpointManager, cfg: TrainedModelConfig | None, where: Path,
                           abstract: Any = None) -> tuple[TrainState, list]:
    """(state, history) of the latest step; CheckpointError naming ``where`` when unreadable.

    abstract: the shape tree of the stored state (None: the planner trainer's state for ``cfg``;
    the predictor's trainer passes its own)."""
    step = mngr.latest_step()
    abstract = jax.eval_shape(lambda: init_state(cfg)) if abstract is None else abstract
    try:
        stored = check_array_store(Path(mngr.directory) / str(step) / "state")
    except Exception as exc:
        raise CheckpointError(
            f"{where}: cannot restore training checkpoint step {step} ({type(exc).__name__}: {exc})"
        ) from exc
    # Compare shapes here: orbax would raise one "Requested shape" error per array from its
    # parallel restore, which is the closed-event-loop race of the module docstring again.
    problems = _stored_shape_mismatches(abstract, stored)
    if problems:
        shown = _first_few(problems)
        raise CheckpointError(
            f"{where}: cannot restore training checkpoint step {step}: the stored weights do not match the config's model ({shown})"
        )
    try:
        out = mngr.restore(
            step,
            args=ocp.args.Composite(state=ocp.args.StandardRestore(abstract), history=ocp.args.JsonRestore()),
        )
    except Exception as exc:
        raise CheckpointError(
            f"{where}: cannot restore training checkpoint step {step} ({type(exc).__name__}: {exc})"
        ) from exc
    return out["state"], list(out["history"] or [])


def _orbax_name(keypath) -> str:
    """The array name orbax gives a leaf in its store: the tree path's keys joined by dots."""
    parts = []
    for k in keypath:
        for attr in ("key", "idx", "name"):
            if hasattr(k, attr):
                parts.append(str(getattr(k, attr)))
                break
        else:
            parts.append(str(k))
    return ".".join(parts)


def _stored_shape_mismatches(abstract: Any, stored: dict[str, tuple[int, ...]]) -> list[str]:
    """Shape differences between a target tree and a store's {name: shape}; [] when the names do
    not line up (orbax then reports the structure itself)."""
    expected = {_orbax_name(k): tuple(v.shape) for k, v in jax.tree_util.tree_flatten_with_path(abstract)[0]}
    if not stored or set(expected) != set(stored):
        return []
    return [f"{n}: expected shape {expected[n]}, found {stored[n]}" for n in sorted(expected) if expected[n] != stored[n]]


def restore_ema_params(path: str | Path, cfg: TrainedModelConfig, abstract: Any = None,
                       kinds: tuple[str, str] = ("an exported planner", "a training directory")) -> Any:
    """EMA weights of the latest checkpoint in a training directory.

    abstract / kinds: for another trainer's directories (the predictor's): the shape tree of its
    stored state (see :func:`restore_training_state`; ``cfg`` then needs only ``.train``) and the
    two layouts the error names when neither is found."""
    path = Path(path).resolve()
    ckpt = path / CHECKPOINT_DIR
    if not ckpt.is_dir():
        raise CheckpointError(f"{path}: neither {kinds[0]} (params/) nor {kinds[1]} (checkpoints/)")
    with checkpoint_manager(path, cfg.train) as mngr:
        if mngr.latest_step() is None:
            raise CheckpointError(f"{ckpt}: contains no checkpoint steps")
        state, _ = restore_training_state(mngr, cfg, path, abstract=abstract)
    return state.ema_params
