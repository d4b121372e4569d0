"""Table II's group files (experiments/table2_benchmark.py): one trained and evaluated
group (or the LQR's evaluation) as ``store/<name>.npz``, so that the table can be
assembled from several invocations, and an invocation run again loads the evaluations
it would repeat: of the same size and runs, and, where it asks, of the same parameters
at the same clean commit (:func:`evaluation_key`)."""

from __future__ import annotations

import hashlib
import io
import json
import os
import zipfile
from concurrent.futures import Future

import common as C
import jax
import numpy as np

from hybrid_lmc_jax.fileio import atomic_write_bytes, clean_json


def _size_key(sz, quick: bool) -> list:
    return [sz.seeds, sz.steps, sz.trials, sz.episode_time, bool(quick)]


def evaluation_key(what) -> str | None:
    """A digest of what an evaluation was made of (a pytree's arrays: dtype, shape,
    bytes; or a config's repr) and of the code's commit, so that a saved evaluation is
    reused only for the same of both; None (nothing reused) where the commit is unknown
    or the tree has uncommitted changes."""
    commit = C.git_commit()
    if commit == "unknown" or commit.endswith("+dirty"):
        return None
    h = hashlib.sha256(commit.encode())
    for leaf in jax.tree_util.tree_leaves(what):
        a = np.asarray(leaf)
        h.update(f"{a.dtype}{a.shape}".encode())
        h.update(a.tobytes())
    return h.hexdigest()[:20]


def save_group(store: str, name: str, sz, quick: bool, runs, cells, records, train_s,
               made_of: str | None = None) -> str:
    """One trained and evaluated group of Table II as ``store/<name>.npz`` (its cells, the
    first trials' trajectories, its curves and training seconds), so the table can be
    assembled from groups trained by separate invocations (e.g. separate GPU jobs).
    ``made_of``: the :func:`evaluation_key` of what was evaluated."""
    meta = {"size": _size_key(sz, quick), "runs": [[r.method, r.task, r.seed] for r in runs],
            "train_s": train_s, "records": records, "commit": C.git_commit(),
            "device": jax.devices()[0].device_kind, "made_of": made_of}
    arrays = {"rmse": cells.rmse, "fell": cells.fell, "lasted": cells.lasted,
              "ret": cells.ret, "dt": np.float64(cells.dt),
              **{f"traj_{k}": v for k, v in cells.traj.items()}}
    buf = io.BytesIO()
    np.savez_compressed(buf, meta=np.asarray(json.dumps(clean_json(meta))), **arrays)
    os.makedirs(store, exist_ok=True)
    return atomic_write_bytes(os.path.join(store, name + ".npz"), buf.getvalue())


def load_group(store: str, name: str, sz, quick: bool, runs, made_of: str | None = None):
    """(cells, records, train_s) of a saved group of the same size and runs (and, given
    ``made_of``, evaluated from what has that :func:`evaluation_key`), else None (with the reason
    printed when a file is there)."""
    path = os.path.join(store, name + ".npz")
    if not os.path.isfile(path):
        return None
    try:
        with np.load(path) as z:
            meta = json.loads(str(z["meta"]))
            want = [[r.method, r.task, r.seed] for r in runs]
            if meta["size"] != _size_key(sz, quick) or meta["runs"] != want:
                print(f"table2: ignoring {path}: it was made for another size or runs "
                      f"(size {meta['size']}, this run {_size_key(sz, quick)})")
                return None
            if made_of is not None and meta.get("made_of") != made_of:
                print(f"table2: {path} was evaluated from other parameters: evaluating again")
                return None
            traj = {k[5:]: z[k] for k in z.files if k.startswith("traj_")}
            cells = C.Cells(z["rmse"], z["fell"], z["lasted"], z["ret"], traj, float(z["dt"]))
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as e:
        print(f"table2: ignoring {path}: unreadable ({type(e).__name__}: {e})")
        return None
    print(f"table2: group {name} from {path} (saved at {meta['commit']} on {meta['device']})")
    return cells, meta["records"], float(meta["train_s"])


def done(value) -> Future:
    """``value`` as a Future that has it (beside the Futures of evaluations running)."""
    fut = Future()
    fut.set_result(value)
    return fut


def saved_evaluation(store, name, sz, quick, runs, made_of: str | None):
    """A saved evaluation of the same size, runs and :func:`evaluation_key` ``made_of``
    (none where the key is None), as a done Future; else None."""
    got = load_group(store, name, sz, quick, runs, made_of) if store and made_of else None
    return None if got is None else done(got)
