"""hybrid_lmc_jax: Hybrid LMC for the wheeled humanoid SATYRR on MuJoCo MJX."""
__version__ = "0.1.0"
