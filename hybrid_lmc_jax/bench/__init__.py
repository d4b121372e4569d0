"""``hlmc bench``: what this machine's first device does with the project's programs.

Five sections by default and two on request (6 and 7), each timed on whatever device JAX
finds (warm-up and compilation apart, ``--reps`` repetitions, the median, the device
synchronized before every clock read; section 7 by the wall clock of a child process):

1. ``physics``  physics steps/s and env steps/s of the SATYRR env with the LQR in the loop
   (zero policy action, ``lqr_in_loop=True``), a jitted ``lax.scan`` of T control ticks
   over ``vmap(env.step)`` of N envs created with ``reset_with`` over case 1; and, in the
   same run, of a bare two-wheel reference model (a free body on two sphere wheels, the
   same 2 ms step and solver options, an LQR on its pitch every physics step, as
   docs/design.md's throughput reference), scanned over the same number of physics steps.
   env / reference is what the env's own work (torso slide, height/yaw PD, references,
   observation, reward, per-env model parameters) costs.
2. ``updates``  updates/s of the vmapped ensemble: the trainer's own ``update_phase`` (a
   ``lax.scan`` of U gradient steps; every member its own minibatch from a replay buffer
   of random transitions; SAC actor + twin critics + temperature, Adam) for M members at
   batch B; one "update" is one gradient step of every member.
3. ``time_to_target``  wall-clock and env steps for ``hybrid_lmc`` on ``velocity``, case 1,
   until the trainer's own evaluation shows a position RMSE <= 0.6 x the LQR's on the same
   evaluation trials, with no trial falling; trained chunk by chunk through
   ``loop.build_program`` with every program compiled ahead of time, so compilation is
   measured apart.
4. ``peer``  brax's ``sac.train`` against our ``sac`` (M = 1) on the same env, the same
   number of envs and the same evaluation (brax's evaluator is swapped for ours while it
   runs): the time each needs to the best evaluation return both reach.
5. ``memory``  peak device memory (``peak_bytes_in_use``) of short training runs over a
   small (envs, buffer) grid, each in a fresh process (the peak counter never resets); on
   a CPU, the planned bytes of the training state instead, labelled so.
6. ``scaling``  the same work on 1, 2, 4, ... devices (``--devices N``; on request).
7. ``newcomer``  ``make train`` as a newcomer runs it, on this machine's CPU (on request;
   about 8 minutes on 2 cores): the Makefile's training in a child process with
   ``JAX_PLATFORMS=cpu``, its wall clock from start to exit (compilation included), the
   ETA of every progress line against the time the bar then took, the policy against
   the LQR on the same evaluation trials, the CPUs and the load average
   (:mod:`~hybrid_lmc_jax.bench.newcomer`). ``--budget`` stops it with SIGINT.

Results go to ``DIR/bench.json`` and ``DIR/bench.md`` (atomic writes, rewritten after
every section, so a run cut short keeps what it finished), and ``DIR/bench.png``, one
panel a section (:mod:`hybrid_lmc_jax.bench.plots`). Sections not run this time are
carried over from the ``bench.json`` already in ``DIR`` if it is of the same mode (full
or quick); the ``## Changes`` section of
``bench.md`` is kept verbatim. ``--quick`` runs tiny sizes and writes to
``experiments/results/quick`` so it never overwrites the committed GPU results.

Full sizes: 1,024 / 4,096 / 16,384 / 65,536 envs x 200 ticks (1,000 physics steps) per
call; M = 1, 2, 5, 10 at batch 256 and 4,096 (256x256, 200 updates per call, a buffer of
100,000 random transitions); sections 3 and 4 train the ``fast`` preset (``--train``
overrides it) for at most 5 M / 2 M env steps (``--steps``) or 300 / 150 s; memory grid
(envs, buffer) = (1,024, 1 M), (4,096, 1 M), (16,384, 1 M), (1,024, 100 k), (1,024, 4 M).
Section 7 takes neither ``--train`` nor ``--steps``: it runs ``make train``'s command.
Default section budgets: 480, 180, 420, 540, 300, 420, 1,800 s (``--budget`` sets all:
each section's, not the run's; ``experiments/gpu_session.sh``'s bench stage therefore runs
one section a command, each with the time then left). On a machine whose commands are
limited to 10 minutes, run one section per command; the others are kept.

A section's time budget is checked between measurements (a jitted call cannot be
interrupted, nor can brax's ``train``): a measurement whose estimated time exceeds what is
left is skipped and recorded as skipped. One failing measurement or section is recorded
(``status``, ``error``) and the rest still run. A KeyboardInterrupt (Ctrl-C, a job
deadline's SIGINT) stops the run after the section it lands in, recorded ``interrupted``,
and ``hlmc bench`` exits 130; section 3 keeps its curve so far (its rows and summary, with
``stopped`` "interrupted"), the other sections keep nothing. Sections 1 and 2 use one
device; sections 3-5 pass ``--devices`` to the trainer (default 1) and brax gets as many.

JSON layout (``schema`` = ``hlmc-bench/1``)::

    {"schema", "quick", "options",
     "environment": {card, platform, device_count, devices_used, versions{jax, jaxlib,
       mujoco, mujoco-mjx, brax, flax, optax}, git_commit, git_dirty, date, python,
       xla_flags, trainer_xla_options (HLMC_XLA_OPTIONS, see xla_options), jax_platforms,
       compilation_cache (JAX_COMPILATION_CACHE_DIR or null)},
     "sections": {NAME: {"number", "title", "status": ok|partial|error|interrupted,
       "error", "traceback"?, "seconds", "budget_s", "measured_at", "card", "commit",
       "trainer_xla_options", "quick", "carried_over", "params": {...}, "rows": [...],
       "summary": {...}}},
     "targets": [{"id", "name", "goal", "value", "figure", "pass": true|false|null,
       "note", "source", "card"}]}

    physics rows:  model (env|reference), envs, ticks_per_call, physics_steps_per_call,
                   compile_s, first_call_s, times_s, median_s, physics_steps_per_s,
                   env_steps_per_s, finite, fell_fraction | upright_fraction, status
                   summary.env_over_reference {envs: ratio of physics steps/s}
    updates rows:  members, batch, hidden, updates_per_call, compile_s, times_s, median_s,
                   updates_per_s, member_updates_per_s, samples_per_s, s_per_update
                   summary.cost_ratio_max_over_min_members {batch: {members, cost_ratio}}
    time_to_target rows: the curve (chunk, env_steps, wall_s, wall_no_compile_s,
                   train_s, wall_with_eval_s, eval_*); summary: lqr_rmse_position,
                   target_rmse_position, best_rmse_position, reached, env_steps_to_target,
                   seconds_to_target (compile in, evaluation out),
                   seconds_to_target_no_compile, train_seconds_to_target,
                   seconds_to_target_with_eval, compile_s, eval_compile_s, stopped
                   (target | steps budget | time budget | section budget | non-finite
                   parameters | interrupted), env_steps_run, seconds_run
    peer rows:     who (ours|brax), env_steps, wall_s, eval_return, eval_rmse_position,
                   eval_fell; summary: target_return, {ours,brax}_max_return,
                   {ours,brax}_seconds_to_target, ratio_brax_over_ours, ...;
                   params.unmatched: what brax's API could not match
    memory rows:   envs, buffer, kind, peak_bytes (null unless measured), planned_bytes,
                   planned {replay buffer, agents, env states, other state},
                   compiled_chunk {argument/output/temp/alias _size_in_bytes} (measured)

    newcomer rows: kind progress (line, t_s, steps, total, rate, eta_s, actual_left_s,
                   eta_error = eta / actual - 1) | kind eval (run, env_steps, wall_s,
                   eval_rmse_position, eval_fell, eval_return); summary: wall_s,
                   returncode, stopped (null | budget), first_progress_s, bar_end_s,
                   after_bar_s, eta_first_error, eta_worst_error, policy_rmse_position
                   (policy.npz's, the best evaluation), policy_final_rmse_position,
                   lqr_rmse_position (same trials), cpus_usable, load_avg_start/end

The targets (:mod:`~hybrid_lmc_jax.bench.targets`): issue 28's goals 1-5 (goal 5 in three
rows), issue 25's time to target and the earlier env >= 65 % of the reference; goals 2
and 3 read ``experiments/results/**/iteration_profile.json`` and
``table2_benchmark.json`` (with the card, commit and date of each file in the row).

Non-finite numbers are written as null.

Layout of this package: :mod:`~hybrid_lmc_jax.bench.plan` (sections, options, sizes, the
TrainConfig of sections 3-6), :mod:`~hybrid_lmc_jax.bench.overrides` (``--train``),
:mod:`~hybrid_lmc_jax.bench.timing`, one module a section
(:mod:`~hybrid_lmc_jax.bench.physics` with :mod:`~hybrid_lmc_jax.bench.reference`,
:mod:`~hybrid_lmc_jax.bench.updates`, :mod:`~hybrid_lmc_jax.bench.time_to_target`,
:mod:`~hybrid_lmc_jax.bench.peer`, :mod:`~hybrid_lmc_jax.bench.memory`,
:mod:`~hybrid_lmc_jax.bench.scaling`, :mod:`~hybrid_lmc_jax.bench.newcomer`), the report
(:mod:`~hybrid_lmc_jax.bench.targets`: the targets; :mod:`~hybrid_lmc_jax.bench.report`:
markdown; :mod:`~hybrid_lmc_jax.bench.plots`: the figure) and the run
(:mod:`~hybrid_lmc_jax.bench.run`). The environment record is
:func:`hybrid_lmc_jax.provenance.environment_record`. This module keeps the names the CLI,
the experiment scripts and the tests use.
"""

from hybrid_lmc_jax.bench.memory import section_memory
from hybrid_lmc_jax.bench.newcomer import eta_errors, parse_progress_line, section_newcomer
from hybrid_lmc_jax.bench.overrides import BenchError, parse_train_overrides
from hybrid_lmc_jax.bench.peer import (
    brax_actor_as_ours,
    check_brax_conversion,
    common_return,
    first_reach,
    no_ratio_reason,
    run_brax_sac,
    section_peer,
    trained,
)
from hybrid_lmc_jax.bench.physics import section_physics
from hybrid_lmc_jax.bench.plan import (
    DEFAULT_OUT,
    DEFAULT_OUT_QUICK,
    DEFAULT_SECTIONS,
    SCHEMA,
    SECTIONS,
    SECTIONS_BY_NAME,
    TARGET_RMSE_FACTOR,
    BenchOptions,
    Plan,
    config_record,
    make_plan,
    options,
    parse_sections,
    sim_options,
    train_config,
)
from hybrid_lmc_jax.bench.reference import TwoWheelReference
from hybrid_lmc_jax.bench.report import (
    CHANGES_DEFAULT,
    CHANGES_HEADING,
    evaluate_targets,
    read_changes,
    render_md,
)
from hybrid_lmc_jax.bench.run import carried_sections, run_bench
from hybrid_lmc_jax.bench.scaling import section_scaling
from hybrid_lmc_jax.bench.targets import result_files
from hybrid_lmc_jax.bench.time_to_target import (
    Curve,
    lqr_evaluation,
    lqr_evaluations,
    section_time_to_target,
    train_curve,
)
from hybrid_lmc_jax.bench.timing import (
    Budget,
    SectionInterrupted,
    block_ready,
    compile_ahead,
    median_of,
    threaded,
    timed,
)
from hybrid_lmc_jax.bench.updates import random_buffer, section_updates, update_program

__all__ = [
    "CHANGES_DEFAULT", "CHANGES_HEADING", "DEFAULT_OUT", "DEFAULT_OUT_QUICK", "DEFAULT_SECTIONS",
    "SCHEMA", "SECTIONS", "SECTIONS_BY_NAME", "TARGET_RMSE_FACTOR", "BenchError", "BenchOptions",
    "Budget", "Curve", "Plan", "SectionInterrupted", "TwoWheelReference", "block_ready",
    "brax_actor_as_ours", "carried_sections", "check_brax_conversion", "common_return",
    "compile_ahead", "config_record", "eta_errors", "evaluate_targets", "first_reach",
    "lqr_evaluation", "lqr_evaluations", "make_plan", "median_of", "no_ratio_reason", "options",
    "parse_progress_line", "parse_sections", "parse_train_overrides", "random_buffer",
    "read_changes", "render_md", "result_files", "run_bench", "run_brax_sac", "section_memory",
    "section_newcomer", "section_peer", "section_physics", "section_scaling",
    "section_time_to_target", "section_updates", "sim_options", "threaded", "timed",
    "train_config", "train_curve", "trained", "update_program",
]
