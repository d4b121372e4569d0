"""How fast this card runs the ensemble update's matmuls on their own (issue 28, goal 1).

experiments/update_profile.py finds the ten-member update at about 2 x one member's
device time, most of the difference in its GEMM fusions (10-20 us each at M = 10). This
script times those matmul shapes alone, outside the update: a chain of ``--chain``
dependent matmuls in one jitted call (each one's output is the next one's input, so
none can be merged or skipped), median of ``--reps`` calls, divided by the chain. Per
shape and precision it reports us per matmul, TFLOP/s and GB/s (operands and result
read and written once), and as the card's own bandwidth roof, an elementwise pass over
as many bytes (x * c + d, timed the same way). The time is wall clock per link, launch
gaps and the call's dispatch included: at small shapes it is latency, not the kernel
(one H200: 9.4 us a link at M = 1 where the update's trace shows 2.8-2.9 us kernels of
the same shape, results/gpu_h200/goal1_probes_de45418/). Compare shapes and precisions
with each other here, and kernel times with experiments/update_profile.py.

Shapes, for M members, batch B and hidden H (twin critics stacked with the members):

- ``hidden``: the critics' hidden layer, a batched matmul [2M, B, H] x [2M, H, H];
- ``wgrad``: its weight gradient, [2M, H, B] x [2M, B, H] (contraction over the batch);
- ``flat``: as many FLOPs as ``hidden`` in one unbatched matmul [2M B, H] x [H, H].

Precisions: ``default`` (XLA's choice for float32: TF32 on an H100), ``highest`` (full
float32), ``bf16`` (bfloat16 operands, float32 results).

    python experiments/gemm_roofline.py              # M = 1, 10 at B = H = 256 (GPU)
    python experiments/gemm_roofline.py --quick      # a small CPU smoke run
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import common as C  # noqa: E402

from hybrid_lmc_jax.fileio import clean_json  # noqa: E402
from hybrid_lmc_jax.provenance import device_info, environment_record  # noqa: E402

PRECISIONS = ("default", "highest", "bf16")
SHAPES = ("hidden", "wgrad", "flat")


def operands(shape: str, m: int, b: int, h: int):
    """(lhs shape, rhs shape, einsum spec) of one matmul of ``shape``."""
    n = 2 * m
    return {"hidden": ((n, b, h), (n, h, h), "nbk,nkh->nbh"),
            "wgrad": ((n, h, b), (n, b, h), "nhb,nbk->nhk"),
            "flat": ((n * b, h), (h, h), "bk,kh->bh")}[shape]


def flops_bytes(shape: str, m: int, b: int, h: int, itemsize: int) -> tuple[float, float]:
    """FLOPs of one matmul and the bytes of its operands (``itemsize`` each) and float32
    result, each moved once."""
    lhs, rhs, _ = operands(shape, m, b, h)
    k = lhs[-1]
    out = lhs[:-1] + rhs[-1:]
    n_out = float(math.prod(out))
    return 2.0 * n_out * k, itemsize * float(math.prod(lhs) + math.prod(rhs)) + 4.0 * n_out


def chain_fn(spec: str, precision: str, chain: int):
    """A jitted (x, w) -> x after ``chain`` dependent matmuls x <- einsum(x, w), each
    matmul's output the next one's left operand (shapes square in the chained dims)."""
    import jax
    import jax.numpy as jnp

    prec = {"default": None, "highest": jax.lax.Precision.HIGHEST, "bf16": None}[precision]

    def f(x, w):
        if precision == "bf16":
            w = w.astype(jnp.bfloat16)
        for _ in range(chain):
            lhs = x.astype(jnp.bfloat16) if precision == "bf16" else x
            x = jnp.einsum(spec, lhs, w, precision=prec, preferred_element_type=jnp.float32)
        return x

    return jax.jit(f)


def timed(fn, args, reps: int) -> tuple[float, float]:
    """(compile seconds, median seconds of ``reps`` synchronized calls after a warm-up)."""
    t = time.perf_counter()
    compiled = fn.lower(*args).compile()
    compile_s = time.perf_counter() - t
    compiled(*args).block_until_ready()
    walls = []
    for _ in range(reps):
        t = time.perf_counter()
        compiled(*args).block_until_ready()
        walls.append(time.perf_counter() - t)
    return compile_s, sorted(walls)[len(walls) // 2]


def measure_gemm(shape: str, m: int, b: int, h: int, precision: str, chain: int,
                 reps: int) -> dict:
    import jax
    import jax.numpy as jnp

    lhs, rhs, spec = operands(shape, m, b, h)
    if b != h:
        raise ValueError(f"a chain of matmuls needs batch == hidden, got {b} and {h}")
    kx, kw = jax.random.split(jax.random.PRNGKey(m))
    x = jax.random.normal(kx, lhs, jnp.float32)
    # variance-preserving weights: a chain of matmuls keeps x of order one
    w = jax.random.normal(kw, rhs, jnp.float32) / jnp.sqrt(float(rhs[-2]))
    compile_s, wall = timed(chain_fn(spec, precision, chain), (x, w), reps)
    flops, nbytes = flops_bytes(shape, m, b, h, 2 if precision == "bf16" else 4)
    us = 1e6 * wall / chain
    return {"shape": shape, "members": m, "batch": b, "hidden": h, "precision": precision,
            "lhs": list(lhs), "rhs": list(rhs), "us": us, "tflops": flops / us / 1e6,
            "gbps": nbytes / us / 1e3, "compile_s": compile_s}


def measure_bandwidth(nbytes: float, chain: int, reps: int) -> dict:
    """The card's elementwise bandwidth over ``nbytes`` read and written per pass."""
    import jax
    import jax.numpy as jnp

    n = int(nbytes // 8)  # float32 read once and written once per pass

    def f(x):
        for _ in range(chain):  # the barrier keeps XLA from fusing the passes into one
            x = jax.lax.optimization_barrier(x * 0.999 + 1e-3)
        return x

    _, wall = timed(jax.jit(f), (jnp.ones((n,), jnp.float32),), reps)
    us = 1e6 * wall / chain
    return {"bytes": 8.0 * n, "us": us, "gbps": 8.0 * n / us / 1e3}


def report(rows: list[dict], roof: dict, env: dict, params: dict) -> str:
    lines = ["# The update's matmuls alone: time, TFLOP/s, GB/s (experiments/gemm_roofline.py)\n",
             f"- device: {env['card']} ({env['platform']}); commit {env['git_commit'][:7]}; "
             f"{env['date']}; jax {env['versions'].get('jax')}",
             f"- batch {params['batch']}, hidden {params['hidden']}; a chain of "
             f"{params['chain']} dependent matmuls a call, median of {params['reps']} calls",
             f"- the card's elementwise bandwidth (x * c + d over {roof['bytes'] / 1e6:.1f} MB "
             f"read and written): **{roof['gbps']:,.0f} GB/s** ({roof['us']:.2f} us a pass)\n",
             "| shape | M | lhs x rhs | precision | us | TFLOP/s | GB/s | x M=1's us |",
             "|---|---|---|---|---|---|---|---|"]
    base = {(r["shape"], r["precision"]): r["us"] for r in rows
            if r["members"] == min(x["members"] for x in rows)}
    for r in rows:
        b = base.get((r["shape"], r["precision"]))
        lines.append(f"| {r['shape']} | {r['members']} | {r['lhs']} x {r['rhs']} | "
                     f"{r['precision']} | {r['us']:.2f} | {r['tflops']:.3g} | "
                     f"{r['gbps']:,.0f} | {r['us'] / b:.2f} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="a small CPU smoke run")
    p.add_argument("--members", default=[1, 10], type=C.positive_list,
                   help="comma-separated member counts (default 1,10)")
    p.add_argument("--precisions", default=list(PRECISIONS),
                   type=lambda t: C.choice_list("--precisions", t, PRECISIONS),
                   help=f"comma-separated, of {', '.join(PRECISIONS)} (default: all)")
    p.add_argument("--out-dir", default=os.path.join(C.ROOT, "experiments", "results"))
    p.add_argument("--work-dir", help="unused (gpu_session.sh's exp stage passes one)")
    a = p.parse_args(argv)
    members = a.members
    precisions = a.precisions
    b, h, chain, reps = (16, 16, 4, 3) if a.quick else (256, 256, 32, 7)
    rows = []
    for m in members:
        for shape in SHAPES:
            for prec in precisions:
                rows.append(measure_gemm(shape, m, b, h, prec, chain, reps))
                r = rows[-1]
                print(f"{shape} M={m} {prec}: {r['us']:.2f} us, {r['tflops']:.3g} TFLOP/s, "
                      f"{r['gbps']:,.0f} GB/s", flush=True)
    largest = max(flops_bytes("hidden", m, b, h, 4)[1] for m in members)
    roof = measure_bandwidth(largest, chain, reps)
    env = environment_record(device_info(), None)
    params = {"batch": b, "hidden": h, "chain": chain, "reps": reps, "members": members}
    doc = {"environment": env, "params": params, "bandwidth": roof, "rows": rows}
    name = "gemm_roofline_quick" if a.quick else "gemm_roofline"
    C.write(a.out_dir, name + ".json", json.dumps(clean_json(doc), indent=1))
    C.write(a.out_dir, name + ".md", report(rows, roof, env, params))
    return 0


if __name__ == "__main__":
    C.run_script(main)
