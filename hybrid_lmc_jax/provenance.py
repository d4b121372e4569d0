"""What made a result: the commit, the package versions, the device and the environment.

One place for the records that ``hlmc bench``, the experiment scripts
(``experiments/common.py`` and the profiles) and ``hlmc info`` write beside their
numbers: :func:`git_state` (HEAD and whether the tracked code differs from it),
:func:`versions` (installed versions of the packages that set the numbers),
:func:`device_info` and :func:`environment_record` (the bench's ``environment`` block).
"""

from __future__ import annotations

import datetime
import importlib.metadata as md
import os
import platform
import subprocess

import jax

from hybrid_lmc_jax import __version__, xla_options

RESULTS_PATH = "experiments/results"  # written by runs: not part of what made them
# the packages whose versions a bench or profile record names
VERSION_PACKAGES = ("jax", "jaxlib", "mujoco", "mujoco-mjx", "brax", "flax", "optax")
# ``hlmc info``'s: those, the LQR's and numpy, and this project
INFO_PACKAGES = (*VERSION_PACKAGES, "control", "numpy", "hybrid_lmc_jax")


def now_iso() -> str:
    """The UTC time now, ISO 8601 to the second."""
    return datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")


def git_state(here: str | None = None) -> tuple[str, bool | None]:
    """(HEAD's hash, whether tracked files other than results differ from it).

    Files under ``experiments/results/`` do not count: a script that writes its JSON and
    then its markdown there would otherwise call its own second file's commit dirty.
    ``HLMC_COMMIT`` in the environment overrides both (hash, clean): for a copied working
    tree whose ``.git`` is not the one the files came from (a GPU machine's copy of the
    checkout). ``here``: the working tree (default: this package's)."""
    given = os.environ.get("HLMC_COMMIT", "").strip()
    if given:
        return given, False
    here = here or os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True,
                                text=True, timeout=20)
        if commit.returncode != 0:
            return "unknown", None
        st = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--",
                             ".", f":(exclude){RESULTS_PATH}"], cwd=here,
                            capture_output=True, text=True, timeout=20)
        return commit.stdout.strip(), (bool(st.stdout.strip()) if st.returncode == 0 else None)
    except (OSError, subprocess.SubprocessError):
        return "unknown", None


def versions(packages: tuple[str, ...] = VERSION_PACKAGES,
             python: bool = False) -> dict[str, str]:
    """{package: installed version} for ``packages`` in order ("not installed" for one
    that is not; ``hybrid_lmc_jax``: its ``__version__``), after ``"python"`` when
    ``python``."""
    out = {"python": platform.python_version()} if python else {}
    for name in packages:
        if name == "hybrid_lmc_jax":
            out[name] = __version__
            continue
        try:
            out[name] = md.version(name)
        except md.PackageNotFoundError:
            out[name] = "not installed"
    return out


def device_info() -> dict:
    """Card, platform and device count (initializes JAX's backend)."""
    devs = jax.devices()
    return {"card": devs[0].device_kind, "platform": devs[0].platform,
            "device_count": len(devs)}


def environment_record(info: dict, devices: int | None) -> dict:
    """The ``environment`` block of a bench or profile record: ``info`` (from
    :func:`device_info`), the devices used, versions, commit, date and the XLA settings."""
    commit, dirty = git_state()
    return {"card": info["card"], "platform": info["platform"],
            "device_count": info["device_count"], "devices_used": devices or 1,
            "versions": versions(), "git_commit": commit, "git_dirty": dirty,
            "date": now_iso(), "python": platform.python_version(),
            "xla_flags": os.environ.get("XLA_FLAGS", ""),
            "trainer_xla_options": xla_options.describe(),
            "jax_platforms": os.environ.get("JAX_PLATFORMS", ""),
            # a persistent compilation cache turns compile times into cache loads
            "compilation_cache": os.environ.get("JAX_COMPILATION_CACHE_DIR") or None}
