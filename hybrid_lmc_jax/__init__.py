"""hybrid_lmc_jax: Hybrid LMC for the wheeled humanoid SATYRR on MuJoCo MJX."""

__version__ = "0.1.0"


def _quiet_mjx_import() -> None:
    """mujoco-mjx prints 'Failed to import warp' on stdout when the optional Warp backend
    is absent (we use its JAX backend); import it once with stdout captured so that
    machine-readable output (``--json``) stays clean."""
    import contextlib
    import io

    with contextlib.redirect_stdout(io.StringIO()):
        try:
            import mujoco.mjx  # noqa: F401
        except ImportError:  # reported properly where it is used
            pass


_quiet_mjx_import()
