"""Generate the tutorial notebooks from plain Python, so they can be reviewed as code.

    python notebooks/make_notebooks.py          # (re)write notebooks/*.ipynb
    python notebooks/make_notebooks.py --check  # exit 1 if a committed notebook is stale

Every notebook is written with its outputs stripped (no outputs, execution_count None) and
deterministic cell ids, so regenerating an unchanged notebook gives a byte-identical file.
``tests/test_notebooks.py`` checks that the committed files equal :func:`render` and
executes them end to end with ``MRRD_FAST=1``.

Common layout of every notebook: a title (with an "Open in Colab" badge once ``REPOSITORY_URL``
names the GitHub repository), an install cell that only installs where ``import mrrd_jax``
fails (e.g. Colab), a setup cell with the
``FAST`` switch (``MRRD_FAST=1`` shrinks every size so CI runs a notebook in a minute or two).

Code cells use only the public, top-level API: ``import mrrd_jax`` and ``from mrrd_jax import``
of names in ``mrrd_jax.__all__`` (:func:`check_public_api` refuses anything else; the prose may
still name modules when it explains the architecture).
"""

from __future__ import annotations

import argparse
import re
import sys
import textwrap
from pathlib import Path

import nbformat
from nbformat.v4 import new_code_cell, new_markdown_cell, new_notebook

HERE = Path(__file__).resolve().parent
# The repository that hosts mrrd-jax, e.g. "https://github.com/<owner>/<name>": the one place to
# set it. pyproject.toml names none yet, so the notebooks carry no Colab badge and their install
# cell installs from MRRD_JAX_SOURCE (a clone's folder); with a GitHub URL here, regenerate to get
# the badge and an install from the repository.
REPOSITORY_URL: str | None = None
COLAB_URL = "https://colab.research.google.com/github/{repo}/blob/main/notebooks/{name}"
BADGE_SVG = "https://colab.research.google.com/assets/colab-badge.svg"


# ----------------------------------------------------------------------------------------------
# Building blocks
# ----------------------------------------------------------------------------------------------


def _src(text: str) -> str:
    return textwrap.dedent(text).strip("\n")


def md(text: str):
    return new_markdown_cell(_src(text))


def code(text: str):
    return new_code_cell(_src(text))


def header(name: str, title: str, intro: str) -> list:
    url = (REPOSITORY_URL or "").rstrip("/")
    source = f"mrrd-jax @ git+{url}" if url else ""  # what the install cell installs where the import fails
    if url.startswith("https://github.com/"):
        where = f"[![Open In Colab]({BADGE_SVG})]({COLAB_URL.format(repo=url.removeprefix('https://github.com/'), name=name)})\n\n"
    else:
        where = ("*Locally, `pip install -e .` in a clone of the mrrd-jax repository is all this notebook needs. "
                 "On Colab (or wherever `import mrrd_jax` fails), copy a clone into the runtime and set "
                 "`MRRD_JAX_SOURCE` in the next cell to its folder.*\n\n")
    badge = md(f"# {title}\n\n" + where + _src(intro))
    install = code(
        f"""
        # Locally, where `import mrrd_jax` already works (`pip install -e .` in a clone), this does nothing.
        # Elsewhere, pip installs MRRD_JAX_SOURCE: the folder of a clone copied into the runtime (e.g.
        # "/content/mrrd_jax") or a pip requirement ("mrrd-jax @ git+https://..."). Colab ships JAX
        # (with CUDA on a GPU runtime), so no CUDA extra is installed.
        MRRD_JAX_SOURCE = "{source}"
        try:
            import mrrd_jax
        except ImportError:
            if not MRRD_JAX_SOURCE:
                raise ImportError("mrrd_jax is not installed: set MRRD_JAX_SOURCE in this cell to the folder of "
                                  "a clone of the repository, then run the cell again") from None
            %pip install -q "{{MRRD_JAX_SOURCE}}"
            import mrrd_jax
        print("mrrd_jax", mrrd_jax.__version__, "from", mrrd_jax.__file__)
        """
    )
    return [badge, install]


FAST_SWITCH = """
    import os

    # MRRD_FAST=1 (set by the test suite) shrinks every size so the notebook runs in a minute or
    # two on a CPU; the numbers it prints are then only a smoke test.
    FAST = os.environ.get("MRRD_FAST", "0") == "1"
"""


def _public_names() -> set:
    try:
        import mrrd_jax
    except ImportError:  # run from a checkout without the package installed
        sys.path.insert(0, str(HERE.parent))
        import mrrd_jax
    return set(mrrd_jax.__all__) | {"__version__", "__file__"}


def check_public_api(name: str, cells: list) -> None:
    """Raise ValueError where a code cell reaches past ``mrrd_jax.__all__`` (e.g. ``mrrd_jax.viz``)."""
    public = _public_names()
    for i, cell in enumerate(cells):
        if cell["cell_type"] != "code":
            continue
        used = re.findall(r"\bmrrd_jax\.(\w+)", cell["source"])  # import mrrd_jax.x, from mrrd_jax.x, mrrd_jax.x
        for group in re.findall(r"\bfrom mrrd_jax import (\([^)]*\)|[^\n]*)", cell["source"]):
            used += re.findall(r"\w+", re.sub(r"#[^\n]*|\bas \w+", "", group))
        bad = sorted(set(used) - public)
        if bad:
            raise ValueError(f"{name}, cell {i}: not in mrrd_jax.__all__: {', '.join(bad)}")


def finish(name: str, cells: list):
    check_public_api(name, cells)
    nb = new_notebook(cells=cells)
    stem = Path(name).stem
    for i, cell in enumerate(nb.cells):
        cell["id"] = f"{stem[:40]}-{i:02d}"  # deterministic ids: stable diffs
        if cell["cell_type"] == "code":
            cell["outputs"] = []
            cell["execution_count"] = None
    nb.metadata = {
        "kernelspec": {"display_name": "Python 3", "language": "python", "name": "python3"},
        "language_info": {"name": "python"},
    }
    nbformat.validate(nb)
    return nb


# ----------------------------------------------------------------------------------------------
# 01_quickstart
# ----------------------------------------------------------------------------------------------


def quickstart():
    name = "01_quickstart.ipynb"
    cells = header(
        name,
        "MRRD quickstart: plan one segment, run one trial",
        """
        Multi-Robot Rolling Diffusion plans a 3.2 s path segment (H = 32 waypoints, dt = 0.1 s) for
        every robot with a diffusion model trained on human walks, steers the samples away from
        predicted humans and obstacles during denoising, and resolves robot-robot conflicts with
        conflict-based search. A rolling horizon executes the first 16 steps and plans again.

        This notebook loads the bundled model, plans one segment for a hand-built scene, then runs
        one full rolling-horizon trial among a simulated (social-force) crowd and animates it.
        """,
    )
    cells += [
        code(
            FAST_SWITCH
            + """
    %matplotlib inline
    import time

    import jax
    import numpy as np
    from IPython.display import Image, Markdown, display

    from mrrd_jax import (STATUS_NAMES, CBSConfig, PlanConfig, SamplerConfig, SegmentState, WorldConfig,
                          animate_trial, load_planner, make_scenarios, markdown_table, plan_segment, plot_segments,
                          plot_trial, rollout, rollout_metrics, summarize)

    if FAST:  # few samples, few denoising steps, a short search, 3 horizons
        world = WorldConfig(max_iterations=3)
        config = PlanConfig(sampler=SamplerConfig(samples=4, steps=4),
                            cbs=CBSConfig(max_expansions=4, node_capacity=16), world=world)
    else:  # the package defaults: SamplerConfig(), CBSConfig(), WorldConfig() (11 horizons)
        world = WorldConfig()
        config = PlanConfig(world=world)
    print("FAST =", FAST, "| backend:", jax.default_backend(), "| devices:", jax.devices())
    print(f"B = {config.sampler.samples} samples per robot, S = {config.sampler.steps} denoising steps, "
          f"at most {config.cbs.max_expansions} CBS expansions, {world.max_iterations} horizons")
    """
        ),
        md(
            """
            ## 1. The bundled planner

            `load_planner()` with no argument loads the model shipped inside the package (a temporal
            U-net trained on ETH + UCY walks; its card is `mrrd_jax/assets/model/MODEL_CARD.md`).
            `load_planner(path)` loads any directory written by the trainer or by an export
            (notebook 03).
            """
        ),
        code(
            """
            planner = load_planner()
            card = planner.card or {}
            print("model:", planner.path)
            print("parameters:", card.get("parameters"), "| trained on:", card.get("data", {}).get("source"),
                  "| steps:", card.get("training", {}).get("steps"))
            print("horizon H =", planner.horizon, "waypoints; urgencies",
                  planner.config.model.u_min, "to", planner.config.model.u_max - 1, "waypoints")
            """
        ),
        md(
            """
            ## 2. One segment for a hand-built scene

            Four robots start on a circle of radius 3.5 m and must cross to the far side, so their
            straight lines meet in the middle, where a pillar stands. Three humans walk in straight
            lines; their *predicted* positions over the horizon, `(M, H, 2)` in metres, are part of
            the state. `SegmentState.create` validates everything (shapes, NaN, starts and goals
            inside the map and clear of obstacles) and raises an error naming the field otherwise.
            """
        ),
        code(
            """
            H = planner.horizon
            angles = np.deg2rad([0.0, 90.0, 180.0, 270.0])
            starts = 3.5 * np.stack([np.cos(angles), np.sin(angles)], axis=-1)  # (N, 2) m
            goals = 3.5 * np.stack([np.cos(angles + 2.7), np.sin(angles + 2.7)], axis=-1)  # (N, 2) m: nearly opposite

            def straight_line(start, velocity, horizon=H, dt=world.dt):
                # predicted human positions (horizon, 2) m for a constant velocity (m/s)
                t = np.arange(horizon)[:, None] * dt
                return np.asarray(start, float)[None] + t * np.asarray(velocity, float)[None]

            humans = np.stack([
                straight_line([-6.0, 2.0], [1.2, 0.0]),
                straight_line([5.0, -1.5], [-1.0, -0.2]),
                straight_line([1.5, -6.0], [0.0, 1.1]),
            ])  # (M, H, 2) m
            obstacles = np.array([[0.0, 0.0, 0.8], [2.6, 2.6, 0.6], [-2.8, -2.2, 0.5]])  # (Q, 3): x, y, r in m

            state = SegmentState.create(positions=starts, goals=goals, humans=humans,
                                        obstacles=obstacles, map="empty")
            print("robots", state.positions.shape, "| humans", state.humans.shape,
                  "| obstacles:", int(np.asarray(state.world_map.circle_mask).sum()))
            """
        ),
        code(
            """
            t0 = time.perf_counter()
            plan = plan_segment(state, planner, key=jax.random.PRNGKey(0), config=config)
            jax.block_until_ready(plan.paths)
            first_s = time.perf_counter() - t0

            t0 = time.perf_counter()
            plan = plan_segment(state, planner, key=jax.random.PRNGKey(0), config=config)
            jax.block_until_ready(plan.paths)
            print(f"first call {first_s:.1f} s (includes compilation), second call {time.perf_counter() - t0:.2f} s")

            print("status per robot:", [STATUS_NAMES[int(s)] for s in plan.status])
            print("urgency per robot (waypoints to the goal):", np.asarray(plan.urgency).tolist())
            print("CBS expansions:", int(plan.expansions), "| conflict-free:", bool(plan.solved),
                  "| remaining conflicts:", int(plan.remaining_conflicts))

            paths = np.asarray(plan.paths)  # (N, H, 2) m
            robot_gap = np.linalg.norm(paths[:, None] - paths[None], axis=-1)  # (N, N, H)
            robot_gap[np.arange(len(paths)), np.arange(len(paths))] = np.inf
            human_gap = np.linalg.norm(paths[:, None] - humans[None], axis=-1)  # (N, M, H)
            print(f"closest robot-robot approach {robot_gap.min():.2f} m (collision below {world.robot_robot_distance:.2f} m), "
                  f"robot-human {human_gap.min():.2f} m (collision below {world.robot_human_distance:.2f} m)")
            """
        ),
        md(
            """
            The plot shows each robot's planned segment (dots every 0.1 s) from its circle to its
            goal star, and each human's predicted path (grey) from the disc at its first step.
            """
        ),
        code(
            """
            fig = plot_segments(state.positions, state.goals, plan.paths, state.humans, state.human_mask, state.world_map,
                                title=f"one planned segment ({int(plan.expansions)} CBS expansions)")
            fig.axes[0].set(xlim=(-7.0, 7.0), ylim=(-7.0, 7.0))  # zoom in on the scene
            fig
            """
        ),
        md(
            """
            ## 3. A full rolling-horizon trial

            `make_scenarios` draws trials like the paper's: starts and goals 7-12 m apart, starts
            more than 1 m from every human. A `"social_force"` crowd is simulated, so no data files
            are needed (`"ucy"` replays real UCY walks when the ETH/UCY folder is available).

            `rollout(scenario, planner, key=..., config=..., timed=True)` runs the rolling-horizon
            loop from Python, calling `plan_segment` once per horizon, and times every planning
            call; it returns the executed trial and the planning time of every horizon. (Without
            `timed=True`, `rollout` runs the same trial as one compiled program, which cannot read
            a clock: notebook 02.) The number of horizons comes from `config.world`.

            Every executed 0.1 s step passes through the reactive safety layer (`config.safety`,
            on by default): it keeps each robot's next step as close to its plan as the humans it
            observes at that step, the other robots and the obstacles allow, so a walker the
            plan did not foresee is still avoided. `PlanConfig(safety=SafetyConfig(enabled=False))`
            executes the plans exactly as they are.

            The first call compiles the planner's programs (cached per array shape and per
            `PlanConfig`; the number of horizons does not matter). The search step is compiled
            only when some segment first needs an expansion, so the trial simply runs twice with
            the same config and key: the first call's time is reported as compilation included,
            and only the second call's per-horizon times (the trajectories are identical) are used
            below. (`warm_up(state, planner, config=config)` compiles every program for a given
            state's shapes up front, the search step included; the evaluation does that.)
            """
        ),
        code(
            """
            n_robots = 3 if FAST else 6
            crowd_steps = world.max_iterations * world.execute + world.horizon  # crowd timeline (steps)
            scenarios = make_scenarios(0, 1, n_robots, "spheres_sparse", "social_force",
                                       n_humans=(6, 10) if FAST else (10, 20), steps=crowd_steps)
            scenario = jax.tree.map(lambda a: a[0], scenarios)  # the single trial, without the trial axis

            key = jax.random.PRNGKey(0)
            t0 = time.perf_counter()
            rollout(scenario, planner, key=key, config=config, timed=True)  # first call: compiles every program
            print(f"first call {time.perf_counter() - t0:.1f} s (includes compilation)")

            result, times = rollout(scenario, planner, key=key, config=config, timed=True)  # (Rollout, (I,) s)
            print("planning time per horizon (s; nan = everyone had arrived):", np.round(times, 3).tolist())
            print("CBS expansions per horizon:", np.asarray(result.expansions).tolist())
            print("robots arrived:", np.asarray(result.arrived).tolist())
            """
        ),
        code(
            """
            import os, tempfile  # the GIF goes to a temporary folder, not into your working directory

            gif_path = os.path.join(tempfile.mkdtemp(prefix="mrrd_quickstart_"), "quickstart.gif")
            gif = animate_trial(gif_path, result.positions, scenario.goals, scenario.robot_mask,
                                result.human_positions, result.human_present, scenario.map,
                                starts=scenario.starts, every=4 if FAST else 2)
            display(Image(filename=str(gif)))
            """
        ),
        code(
            """
            plot_trial(None, result.positions, scenario.goals, scenario.robot_mask, result.human_positions,
                       result.human_present, scenario.map, starts=scenario.starts, human_trail=None)
            """
        ),
        md(
            """
            ## 4. Metrics

            All metrics come from the *executed* trajectories: collisions robot-robot (R-R),
            robot-human (R-H) and robot-obstacle (R-O) checked at every step and 5 sub-steps, the
            mean final goal distance GR, travel time T_T, total planning time T_P and the mean
            acceleration. With `FAST` the trial stops after 3 horizons (4.8 s), before most robots
            can arrive, and 4 samples per robot leave less choice than the default 16.
            """
        ),
        code(
            """
            m = rollout_metrics(result, scenario, times, world=world)
            for name in ("rr", "rh", "ro", "arrival", "arrival_rate", "gr", "tt", "tp", "acc",
                         "min_human_distance", "min_robot_distance", "min_obstacle_sdf", "max_speed"):
                value = m[name]
                print(f"{name:>20}: {value:.3f}" if isinstance(value, float) else f"{name:>20}: {value}")
            display(Markdown(markdown_table(summarize([m], world), label=f"{n_robots} robots, 1 trial")))
            """
        ),
        md(
            """
            Next: `02_vmapped_evaluation.ipynb` runs many trials at once with the compiled planner,
            and `03_training.ipynb` trains a model of your own.
            """
        ),
    ]
    return name, finish(name, cells)


# ----------------------------------------------------------------------------------------------
# 02_vmapped_evaluation
# ----------------------------------------------------------------------------------------------


def vmapped_evaluation():
    name = "02_vmapped_evaluation.ipynb"
    cells = header(
        name,
        "MRRD evaluation: many trials at once",
        """
        `rollout_batch` runs many rolling-horizon trials in one compiled program: the whole
        segment search (one batched diffusion call, then conflict-based search in a
        `lax.while_loop`; `make_compiled_planner` gives it as a pure `plan_fn(key, state)`) sits
        inside a `lax.scan` over horizons, which is `vmap`ped over trials, and the trial axis is
        sharded over every local device. This notebook measures the success rate and the
        planning time against the number of robots, compares the paper's sequential ("no
        parallelization") ablation, and explains how to run on GPUs.
        """,
    )
    cells += [
        code(
            FAST_SWITCH
            + """
    %matplotlib inline
    import time

    import jax
    import numpy as np
    from IPython.display import Image, Markdown, display
    from matplotlib.figure import Figure

    from mrrd_jax import (CBSConfig, PlanConfig, SamplerConfig, SegmentState, WorldConfig, batch_rollout_metrics,
                          load_planner, make_scenarios, markdown_table, pad_trials, plan_segment,
                          planning_time_histogram, rollout, rollout_batch, summarize)

    if FAST:
        ROBOT_COUNTS, TRIALS, HOST_TRIALS, ABLATION_SEGMENTS = (2, 4), 4, 1, 2
        N_HUMANS = (6, 10)
        world = WorldConfig(max_iterations=3)
        config = PlanConfig(sampler=SamplerConfig(samples=4, steps=4),
                            cbs=CBSConfig(max_expansions=4, node_capacity=16), world=world)
    else:  # the package defaults: SamplerConfig(), CBSConfig(), WorldConfig() (11 horizons)
        ROBOT_COUNTS, HOST_TRIALS, ABLATION_SEGMENTS = (2, 4, 6, 8), 2, 5
        TRIALS = 8 if jax.default_backend() == "cpu" else 64  # a CPU needs minutes per robot count
        N_HUMANS = (10, 20)
        world = WorldConfig()
        config = PlanConfig(world=world)
    MAP = "empty"
    CROWD_STEPS = world.max_iterations * world.execute + world.horizon  # crowd timeline (steps)
    BUDGET = world.execute * world.dt  # s: planning must finish while the last segment executes

    planner = load_planner()
    print("FAST =", FAST, "| backend:", jax.default_backend(), "| devices:", jax.devices())
    print(f"robots {ROBOT_COUNTS}, {TRIALS} trials each | B = {config.sampler.samples} samples per robot, "
          f"S = {config.sampler.steps} steps, at most {config.cbs.max_expansions} CBS expansions, "
          f"{world.max_iterations} horizons")
    """
        ),
        md(
            """
            ## 1. Scenarios with a fixed number of robot slots

            Compiled code is specialised to array shapes, so every robot count gets the same number
            of robot *slots* (`robot_capacity`, the largest count) and a mask: unused slots hold
            still and are ignored by the search and by every metric. One compilation then serves
            every robot count.
            """
        ),
        code(
            """
            SLOTS = max(ROBOT_COUNTS)
            scenarios = {
                n: make_scenarios(100 + n, TRIALS, n, MAP, "social_force", n_humans=N_HUMANS,
                                  steps=CROWD_STEPS, robot_capacity=SLOTS)
                for n in ROBOT_COUNTS
            }
            sc = scenarios[ROBOT_COUNTS[0]]
            print("starts", sc.starts.shape, "(trials, slots, 2) | robot_mask", sc.robot_mask.shape,
                  "| crowd", sc.crowd.positions.shape, "(trials, human slots, steps, 2)")
            """
        ),
        md(
            """
            ## 2. The batched rollout

            `rollout_batch(scenarios, planner, keys=keys, config=config)` runs all trials in one
            compiled call; the compiled program is built once per planner, `PlanConfig` and
            predictor and reused, so one compilation serves every robot count here (same slots,
            same shapes). The trial count must be a multiple of the number of local devices;
            `pad_trials(keys, scenarios, multiple)` repeats the last trial and returns the true
            count, so the padding can be sliced off. A batch takes as long as its slowest trial
            (the search loop runs until every trial's search has stopped).
            """
        ),
        code(
            """
            def run_batch(n, seed=0):
                keys = jax.random.split(jax.random.PRNGKey(seed), TRIALS)
                keys, padded, count = pad_trials(keys, scenarios[n], jax.local_device_count())
                out = rollout_batch(padded, planner, keys=keys, config=config)  # Rollout with a leading trial axis
                jax.block_until_ready(out.positions)
                return jax.tree.map(lambda a: a[:count], out)

            t0 = time.perf_counter()
            run_batch(ROBOT_COUNTS[0])
            print(f"first call: {time.perf_counter() - t0:.1f} s (compilation included, once for every robot count)")

            results, batch_s = {}, {}
            for n in ROBOT_COUNTS:
                t0 = time.perf_counter()
                results[n] = run_batch(n)
                batch_s[n] = time.perf_counter() - t0
                print(f"{n} robots: {TRIALS} trials x {world.max_iterations} horizons in {batch_s[n]:.2f} s")
            """
        ),
        md(
            """
            ## 3. Metrics

            `batch_rollout_metrics` computes every trial's metrics in one vmapped call;
            `summarize` averages over *all* trials, failed ones included. SR is the fraction of
            trials without any collision. T_P is `n/a` here: a compiled rollout cannot time its
            own horizons (section 4 measures it).
            """
        ),
        code(
            """
            summaries = {n: summarize(batch_rollout_metrics(results[n], scenarios[n], world=world), world)
                         for n in ROBOT_COUNTS}
            lines = []
            for n in ROBOT_COUNTS:
                rows = markdown_table(summaries[n], label=f"{n} robots").strip().splitlines()
                lines += rows if not lines else rows[2:]  # one header, one row per robot count
            display(Markdown("\\n".join(lines)))
            """
        ),
        md(
            """
            ## 4. Planning time per horizon

            `rollout(trial, planner, key=..., config=..., timed=True)` runs the same rolling
            horizon from Python with `plan_segment` and times every planning call. The trials are
            cut down to their real robots, so the planner works on exactly `n` robots, and every
            robot count compiles programs of its own shapes. The warm-up is a full, untimed run of
            each robot count's first trial with the same config; the timed runs follow it. If a
            timed trial is the first to need a search expansion, its planning time includes
            compiling the search step once (`warm_up` avoids that; see notebook 01).
            """
        ),
        code(
            """
            def real_robots(scenario, n):
                # the same trials with only their first n robot slots (all real)
                return scenario.replace(starts=scenario.starts[:, :n], goals=scenario.goals[:, :n],
                                        robot_mask=scenario.robot_mask[:, :n])

            host_times = {}
            for n in ROBOT_COUNTS:
                trials = real_robots(scenarios[n], n)
                times = []
                for k in range(HOST_TRIALS):
                    trial = jax.tree.map(lambda a: a[k], trials)
                    key = jax.random.PRNGKey(k)
                    if k == 0:  # warm-up: compiles this robot count's programs (same config, not timed)
                        rollout(trial, planner, key=key, config=config, timed=True)
                    times.append(rollout(trial, planner, key=key, config=config, timed=True)[1])
                host_times[n] = np.concatenate(times)  # (HOST_TRIALS * I,) s, NaN = did not plan
                print(f"{n} robots: mean {np.nanmean(host_times[n]):.3f} s, max {np.nanmax(host_times[n]):.3f} s "
                      f"per horizon (budget {BUDGET:.1f} s)")
            """
        ),
        code(
            """
            counts = np.asarray(ROBOT_COUNTS)
            fig = Figure(figsize=(10.5, 3.8), layout="constrained")
            ax_sr, ax_tp = fig.subplots(1, 2)
            ax_sr.plot(counts, [summaries[n]["sr"] for n in ROBOT_COUNTS], "o-", label="success (no collision)")
            ax_sr.plot(counts, [summaries[n]["arrival"] for n in ROBOT_COUNTS], "s--", label="all robots arrived")
            ax_sr.set(xlabel="robots", ylabel=f"fraction of {TRIALS} trials", ylim=(-0.05, 1.05), xticks=counts,
                      title="success rate")
            ax_sr.legend()

            mean_t = np.array([np.nanmean(host_times[n]) for n in ROBOT_COUNTS])
            lo = mean_t - np.array([np.nanmin(host_times[n]) for n in ROBOT_COUNTS])
            hi = np.array([np.nanmax(host_times[n]) for n in ROBOT_COUNTS]) - mean_t
            ax_tp.errorbar(counts, mean_t, yerr=[lo, hi], fmt="o-", capsize=4, label="plan_segment (mean, min-max)")
            amortised = [batch_s[n] / max(int(np.asarray(results[n].planned_flag).sum()), 1) for n in ROBOT_COUNTS]
            ax_tp.plot(counts, amortised, "s--", label="batched rollout / planned trial-horizons")
            ax_tp.axhline(BUDGET, color="tab:red", ls=":", label=f"budget {BUDGET:.1f} s")
            ax_tp.set(xlabel="robots", ylabel="s per horizon", yscale="log", xticks=counts,
                      title=f"planning time ({jax.default_backend()})")
            ax_tp.legend(fontsize=8)
            fig
            """
        ),
        code(
            """
            png = planning_time_histogram({f"{n} robots": host_times[n] for n in ROBOT_COUNTS},
                                          "planning_times.png", budget=BUDGET)
            display(Image(filename=str(png)))
            """
        ),
        md(
            """
            ## 5. Ablation: sequential root generation

            The paper's "Ours (No Parallelization)" generates the root samples robot by robot
            instead of in one batched diffusion call: `plan_segment(..., sequential_root=True)`.
            Both use the same key folding, so the samples agree up to float rounding and the plans
            normally match; only the time differs. The segments below are the first horizons of
            the largest robot count's trials, with the crowd's true next 3.2 s as the prediction.
            """
        ),
        code(
            """
            n = max(ROBOT_COUNTS)
            sc, H = scenarios[n], planner.horizon

            def first_segment(k):
                # SegmentState of trial k at t = 0: its n robots, perfectly predicted humans, its map
                return SegmentState.create(
                    positions=sc.starts[k, :n], goals=sc.goals[k, :n],
                    humans=sc.crowd.positions[k, :, :H], human_mask=sc.crowd.present[k, :, :H],
                    map=jax.tree.map(lambda a: a[k], sc.map))

            def timed(state, key, sequential):
                t0 = time.perf_counter()
                p = plan_segment(state, planner, key=key, config=config, sequential_root=sequential)
                jax.block_until_ready(p.paths)
                return p, time.perf_counter() - t0

            states = [first_segment(k) for k in range(min(ABLATION_SEGMENTS, TRIALS))]
            for k, state in enumerate(states):  # warm-up: compile both drivers (and every search step used)
                for sequential in (False, True):
                    timed(state, jax.random.PRNGKey(k), sequential)

            rows = ["| segment | batched (s) | sequential (s) | slow-down | expansions | max path difference (m) |",
                    "|---:|---:|---:|---:|---:|---:|"]
            for k, state in enumerate(states):
                (p_b, t_b), (p_s, t_s) = (timed(state, jax.random.PRNGKey(k), s) for s in (False, True))
                diff = float(np.abs(np.asarray(p_b.paths) - np.asarray(p_s.paths)).max())
                rows.append(f"| {k} | {t_b:.3f} | {t_s:.3f} | {t_s / t_b:.1f}x | "
                            f"{int(p_b.expansions)} / {int(p_s.expansions)} | {diff:.1e} |")
            display(Markdown(f"**{n} robots**, {config.sampler.samples} samples per robot\\n\\n" + "\\n".join(rows)))
            """
        ),
        md(
            """
            ## 6. GPUs and several devices

            **GPU runtime.** Everything above runs unchanged on a GPU; only the JAX install differs.

            * Locally (Linux, NVIDIA driver installed): `pip install -U "jax[cuda12]"` (or the
              package's extra: `pip install -e '.[cuda12]'`), then check that `jax.devices()`
              lists a `CudaDevice`. Do not set `JAX_PLATFORMS=cpu`.
            * Colab: *Runtime > Change runtime type*, pick a GPU (for example T4), then rerun
              the notebook from the top. Colab's JAX already includes CUDA, which is why the
              install cell installs mrrd-jax without any CUDA extra.

            With `FAST = False` the setup cell runs 8 trials per robot count on a CPU and 64 on
            an accelerator; raise `TRIALS` further on a GPU (one call holds hundreds of trials).

            **Sharding the trial axis.** `rollout_batch` splits the trial axis over every
            device in `jax.local_devices()` (a 1-D mesh named `"trials"` with `shard_map`: each
            device runs the vmapped rollout on its own trials, with no communication). The trial
            count must be a multiple of the device count: `pad_trials(keys, scenarios, multiple)`
            pads it, and the results equal an unsharded run. Pass `rollout_batch(..., shard=False)`
            to keep one device. To try sharding on a CPU, set `XLA_FLAGS=--xla_force_host_platform_device_count=4`
            before JAX is imported (restart the kernel first): JAX then shows four CPU devices.

            For the paper's tables (many trials per setting, resumable result files) use the
            command line: `mrrd-jax eval --robots 6 --trials 50 --crowd ucy --out results/empty_6`.
            """
        ),
        code(
            """
            print("default backend:", jax.default_backend())
            for d in jax.devices():
                print(" ", d, "|", d.device_kind)
            print(f"rollout_batch shards over {jax.local_device_count()} local device(s); "
                  f"{TRIALS} trials are padded to a multiple of that")
            """
        ),
    ]
    return name, finish(name, cells)


# ----------------------------------------------------------------------------------------------
# 03_training
# ----------------------------------------------------------------------------------------------


def training():
    name = "03_training.ipynb"
    cells = header(
        name,
        "Training an MRRD model",
        """
        The planner's model is a DDPM over 3.2 s paths (H = 32 waypoints), conditioned on the
        goal (relative to the start) and an *urgency* u: the number of waypoints in which the
        walker reaches its goal, so a small u means a fast walk. This notebook trains a model on
        synthetic walks (no data files needed), watches the loss, samples paths at several
        urgencies, exports the weights with orbax and loads them back as a planner.
        """,
    )
    cells += [
        code(
            FAST_SWITCH
            + """
    %matplotlib inline
    import json
    import time
    import warnings
    from pathlib import Path

    import jax
    import numpy as np
    from matplotlib.figure import Figure

    from mrrd_jax import (ModelConfig, TrainConfig, TrainedModelConfig, count_params, export_params, load_planner,
                          train_model, training_banks)

    warnings.filterwarnings("ignore", message="Some donated buffers were not usable")  # CPUs cannot donate
    warnings.filterwarnings("ignore", message="IProgress not found")  # no ipywidgets: text progress bar

    if FAST:  # a tiny U-net and 30 steps: a smoke test, the samples will be poor
        model_cfg = ModelConfig(base_channels=8, channel_mults=(1, 2), context_dim=32, groups=4)
        train_cfg = TrainConfig(steps=30, batch_size=32, learning_rate=1e-3, warmup_steps=5, log_every=5,
                                val_every=15, val_batches=2, checkpoint_every=30)
        SYNTHETIC_PATHS = 200
    else:  # the bundled architecture (~0.46 M parameters), a few hundred steps
        model_cfg = ModelConfig()
        train_cfg = TrainConfig(steps=400, batch_size=128, learning_rate=1e-3, warmup_steps=50, log_every=20,
                                val_every=100, checkpoint_every=200)
        SYNTHETIC_PATHS = 2000
    cfg = TrainedModelConfig(model=model_cfg, train=train_cfg)
    RUN_DIR = Path("mrrd_runs") / ("synthetic_fast" if FAST else "synthetic")  # orbax checkpoints, history
    EXPORT_DIR = Path("mrrd_runs") / ("planner_fast" if FAST else "planner")  # the exported planner
    print("FAST =", FAST, "| backend:", jax.default_backend())
    """
        ),
        md(
            """
            ## 1. Training windows

            `training_banks("synthetic")` simulates human-like walks (unicycles with drifting
            preferred speeds, smooth turns toward random waypoints, occasional stops). Every
            training step cuts random 32-waypoint windows from these tracks: an urgency u is drawn
            first, then a window start with at least u waypoints left, and waypoint u becomes the
            goal. Paths are expressed relative to the window start and rotated at random.
            """
        ),
        code(
            """
            train_bank, val_bank, data_info = training_banks("synthetic", synthetic_paths=SYNTHETIC_PATHS)
            print(json.dumps({k: data_info[k] for k in ("source", "train_tracks", "val_tracks", "train_window_starts",
                                                        "track_length_s")}, indent=1))

            fig = Figure(figsize=(5.0, 5.0), layout="constrained")
            ax = fig.subplots()
            tracks, lengths = np.asarray(train_bank.tracks), np.asarray(train_bank.lengths)
            for track, length in zip(tracks[:25], lengths[:25]):
                ax.plot(track[:length, 0], track[:length, 1], lw=0.8)
            ax.set(aspect="equal", xlabel="x (m)", ylabel="y (m)", title="25 synthetic walks")
            fig
            """
        ),
        md(
            """
            ## 2. Train

            `train_model` (the function `train` of the module `mrrd_jax.train`) runs the trainer
            (AdamW with warm-up and cosine decay, an EMA of the weights, periodic validation,
            orbax checkpoints, `history.json` and `loss.png` in `RUN_DIR`); `export_params` then
            writes the EMA weights as a planner directory (`EXPORT_DIR`).
            With `resume=True` (the default) rerunning continues from the latest checkpoint; here
            every run starts over. `mrrd-jax train --export DIR` (or
            `mrrd_jax.workflows.train_and_export`) does both and adds sample statistics to the
            model card.
            """
        ),
        code(
            """
            t0 = time.perf_counter()
            out = train_model(cfg, train_bank, val_bank, RUN_DIR, resume=False, extra_config=data_info)
            history = out["history"]  # one entry per logging window (also in RUN_DIR / "history.json")
            val_losses = [h["val_loss"] for h in history if "val_loss" in h]
            print(f"{out['final_step']} steps in {time.perf_counter() - t0:.0f} s (compilation {out['compile_s']:.0f} s, "
                  f"then {out['steps_per_s']:.1f} steps/s)")
            print(f"final train loss {history[-1]['loss']:.3f}, validation loss {val_losses[-1]:.3f} "
                  f"(predicting zero noise scores 1.0)")

            ema = out["state"].ema_params  # the EMA weights are what a planner uses
            card = {"name": "notebook model (synthetic walks)", "parameters": count_params(ema), "data": data_info,
                    "training": {"steps": out["final_step"], "final_train_loss": history[-1]["loss"],
                                 "final_val_loss": val_losses[-1]}}
            print("exported to", export_params(EXPORT_DIR, ema, cfg, card))
            """
        ),
        code(
            """
            fig = Figure(figsize=(6.0, 3.5), layout="constrained")
            ax = fig.subplots()
            ax.plot([h["step"] for h in history], [h["loss"] for h in history], label="train (mean per window)")
            val = [(h["step"], h["val_loss"]) for h in history if "val_loss" in h]
            ax.plot(*zip(*val), "o-", label="validation (EMA weights)")
            ax.axhline(1.0, color="grey", ls="--", lw=1, label="predict zero noise")
            ax.set(xlabel="step", ylabel="epsilon MSE", yscale="log", title="loss")
            ax.legend()
            fig
            """
        ),
        md(
            """
            ## 3. Load the planner back

            The export is a plain directory: `config.json` (the `TrainedModelConfig`), `params/` (an
            orbax checkpoint of the EMA weights) and `model_card.json`. `load_planner` reads it,
            and reads a training directory too (the EMA weights of its latest checkpoint); both
            hold the same weights.
            """
        ),
        code(
            """
            planner = load_planner(EXPORT_DIR)
            from_run = load_planner(RUN_DIR)
            same = all(np.array_equal(a, b) for a, b in zip(jax.tree.leaves(planner.params),
                                                            jax.tree.leaves(from_run.params)))
            print("export:", sorted(p.name for p in EXPORT_DIR.iterdir()))
            print("training dir:", sorted(p.name for p in RUN_DIR.iterdir()))
            print(f"{count_params(planner.params)} parameters | export and training dir hold the same weights: {same}")
            print("model card:", planner.card["training"])
            """
        ),
        md(
            """
            ## 4. Samples at several urgencies

            `Planner.sample` draws unguided paths from a start toward a goal 8 m away. In 3.1 s a
            walker with urgency u covers about H / u of the distance, so a small u gives long,
            fast paths. The bundled model (16k steps on ETH + UCY) is shown for comparison. A few
            hundred steps give walks that head for the goal but are jittery and barely follow the
            urgency yet; after the 30 `FAST` steps the paths are still noise.
            """
        ),
        code(
            """
            URGENCIES, COLORS = (50, 100, 180), ("tab:red", "tab:orange", "tab:blue")
            start, goal = np.zeros(2), np.array([8.0, 0.0])
            N_SAMPLES = 8 if FAST else 16
            distance = float(np.linalg.norm(goal - start))

            fig = Figure(figsize=(11.0, 4.2), layout="constrained")
            for ax, (label, model) in zip(fig.subplots(1, 2), [("this notebook's model", planner),
                                                               ("bundled model", load_planner())]):
                for u, color in zip(URGENCIES, COLORS):
                    paths = model.sample(jax.random.PRNGKey(u), start, goal, u, N_SAMPLES)  # (n, H, 2) m
                    progress = distance - np.linalg.norm(paths[:, -1] - goal, axis=-1)
                    for path in paths:
                        ax.plot(path[:, 0], path[:, 1], color=color, alpha=0.5, lw=1.0)
                    ax.plot([], [], color=color, label=f"u = {u}: progress {progress.mean():.1f} m "
                                                       f"(H/u x d = {model.horizon / u * distance:.1f} m)")
                ax.plot(*start, "ks")
                ax.plot(*goal, "k*", ms=12)
                ax.set(aspect="equal", xlim=(-1.5, 9.0), ylim=(-3.5, 3.5), xlabel="x (m)", ylabel="y (m)", title=label)
                ax.legend(fontsize=8, loc="lower right")
            fig
            """
        ),
        md(
            """
            To plan with the new model, pass it wherever a planner is taken:
            `plan_segment(state, load_planner("mrrd_runs/planner"), key=key)` for one segment,
            `rollout(scenario, planner, key=key, config=config)` for one trial, or
            `rollout_batch(scenarios, planner, keys=keys, config=config)` for many (notebooks 01
            and 02).

            ## 5. Training on ETH/UCY

            The bundled model was trained on the public ETH and UCY pedestrian recordings, which
            this repository does not contain. With a folder laid out like the public release
            (`eth/`, `hotel/`, `extra/` with 4-column `frame ped x y` files, and
            `raw/eth/seq_eth/obsmat.txt`):

            ```bash
            mrrd-jax train --data /path/to/eth_ucy --steps 16000 --out runs/eth_ucy --export my_planner
            ```

            or, from Python, `training_banks("/path/to/eth_ucy")` in place of `"synthetic"` above.
            Tracks are resampled to 0.1 s; ETH's `biwi_eth.txt` runs on a stretched clock, so its
            scene is read from `raw/eth/seq_eth/obsmat.txt` instead. `--data auto` uses the real
            data when the folder is found (the `MRRD_DATA` variable, or `shared/data/eth_ucy` beside the repository)
            and synthetic walks otherwise. Rerunning the same command resumes from the latest
            checkpoint. `python train/train_bundled.py` reproduces the bundled model (about 30
            minutes on 2 CPU cores).
            """
        ),
    ]
    return name, finish(name, cells)


def build_notebooks() -> dict:
    """{file name: NotebookNode} for every tutorial notebook."""
    out = {}
    for build in (quickstart, vmapped_evaluation, training):
        name, nb = build()
        out[name] = nb
    return out


def render(nb) -> str:
    """The exact text written for a notebook (nbformat's JSON plus a final newline)."""
    return nbformat.writes(nb) + "\n"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="only check that the committed notebooks are up to date")
    args = parser.parse_args(argv)
    stale = []
    for name, nb in build_notebooks().items():
        path = HERE / name
        text = render(nb)
        if args.check:
            if not path.exists() or path.read_text(encoding="utf-8") != text:
                stale.append(name)
        else:
            path.write_text(text, encoding="utf-8")
            print("wrote", path)
    if stale:
        print("stale notebooks (run python notebooks/make_notebooks.py):", ", ".join(stale), file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
