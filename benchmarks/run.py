"""``python -m benchmarks [--tiny]``: measure the engine side by side, write RESULTS.md.

Every ratio is measured in one invocation on the same machine (shared machines are noisy):
each timing is the best of several repetitions of an already-compiled program.
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import time
from pathlib import Path

import jax

from dtguided.algos.train import compile_iteration, init_run, stack_runs
from dtguided.experiments.grid import GridSpec, run_grid
from dtguided.experiments.output import versions
from dtguided.experiments.presets import make_agent
from dtguided.experiments.problems import make_problem
from dtguided.experiments.store import Store

RESULTS = Path(__file__).with_name("RESULTS.md")


def best_of(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def engine_rate(problem, kind: str, seeds: int, iterations: int, repeats: int) -> dict:
    """Env steps/s of ``iterations`` compiled iterations over ``seeds`` runs (compile apart)."""
    agent = make_agent(kind, problem)
    params = stack_runs(problem.params_for(range(seeds)))
    # Room for 10,000 episodes per run: a finished run is frozen, and should not be here.
    states = [init_run(s, problem.env, problem.params(s), agent, 10_000) for s in range(seeds)]
    state = stack_runs(states)
    compiled, compile_seconds = compile_iteration(problem.env, agent, state, params)
    holder = {"state": compiled(state, params)}

    def run() -> None:
        for _ in range(iterations):
            holder["state"] = compiled(holder["state"], params)
        jax.block_until_ready(holder["state"])

    began = time.time()
    seconds = best_of(run, repeats)
    ended = time.time()
    steps = iterations * agent.ppo.n_steps * seeds
    return {
        "span": (began, ended, repeats * steps),
        "steps_per_s": steps / seconds,
        "seconds": seconds,
        "steps": steps,
        "compile_s": compile_seconds,
        "with_compile_steps_per_s": steps / (seconds + compile_seconds),
    }


def _worker_rate(args: tuple[str, int, int, int]) -> dict:
    kind, seeds, iterations, repeats = args
    return engine_rate(make_problem("cartpole"), kind, seeds, iterations, repeats)


def process_rate(kind: str, seeds: int, iterations: int, repeats: int) -> dict:
    """The same work split over one single-threaded, core-pinned process per core (as
    ``--executor process`` runs grid jobs): aggregate env steps/s of the workers together."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    from dtguided.experiments.executors import available_cores, pin_worker

    cores = available_cores()
    context = multiprocessing.get_context("spawn")
    share = max(1, seeds // len(cores))
    with ProcessPoolExecutor(
        len(cores),
        mp_context=context,
        initializer=pin_worker,
        initargs=(cores, context.Value("i", 0), context.Queue()),
    ) as pool:
        rates = list(pool.map(_worker_rate, [(kind, share, iterations, repeats)] * len(cores)))
    # Conservative: all workers' timed steps over the wall-clock span from the first start to
    # the last end (any time one worker ran alone counts against the total).
    start = min(r["span"][0] for r in rates)
    end = max(r["span"][1] for r in rates)
    return {"steps_per_s": sum(r["span"][2] for r in rates) / (end - start)}


def sb3_rate(steps: int) -> dict | None:
    """Stable-Baselines3 PPO (defaults, one env) on gymnasium's CartPole, gravity 9.81, cap 100."""
    try:
        import gymnasium as gym
        import torch
        from stable_baselines3 import PPO
    except ImportError:
        return None
    torch.set_num_threads(1)

    def make():
        env = gym.make("CartPole-v1", max_episode_steps=100)
        env.unwrapped.gravity = 9.81
        return env

    start = time.perf_counter()
    model = PPO("MlpPolicy", make(), seed=0, device="cpu")
    setup = time.perf_counter() - start
    seconds = best_of(lambda: model.learn(steps, reset_num_timesteps=True), 1)
    return {"steps_per_s": steps / seconds, "seconds": seconds, "setup_s": setup}


def grid_cost(spec: GridSpec) -> dict:
    """Wall time of a reduced paper grid, run as ``dtguided reproduce`` runs it."""
    import tempfile

    with tempfile.TemporaryDirectory() as folder, Store(Path(folder)) as store:
        start = time.perf_counter()
        run_grid(spec, store)
        wall = time.perf_counter() - start
        steps = int(store.cells()["env_steps"].sum())
    return {"seconds": wall, "env_steps": steps}


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    libs = ", ".join(f"{k} {v}" for k, v in versions().items())
    return f"{cpu}, {cores} cores, {jax.devices()[0].platform}; {libs}"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks", description=__doc__)
    parser.add_argument(
        "--tiny",
        action="store_true",
        help="a seconds-long run that only proves the benchmark works",
    )
    parser.add_argument("--out", type=Path, default=RESULTS, help="where to write the table")
    args = parser.parse_args(argv)
    tiny = args.tiny
    repeats, iterations = (1, 1) if tiny else (3, 3)
    cart, maze = make_problem("cartpole"), make_problem("maze", 8)
    rows: list[tuple[str, str]] = []

    def note(name: str, value: str) -> None:
        rows.append((name, value))
        print(f"{name}: {value}", flush=True)

    seeds_main = 4 if tiny else 100
    one = engine_rate(cart, "ppo", 1, iterations, repeats)
    many = engine_rate(cart, "ppo", seeds_main, iterations, repeats)
    note(
        "engine PPO, cart pole, 1 seed",
        f"{one['steps_per_s']:,.0f} steps/s "
        f"({one['with_compile_steps_per_s']:,.0f} with compile, compile {one['compile_s']:.1f} s)",
    )
    note(
        f"engine PPO, cart pole, {seeds_main} seeds",
        f"{many['steps_per_s']:,.0f} steps/s "
        f"({many['with_compile_steps_per_s']:,.0f} with compile)",
    )
    split = process_rate("ppo", seeds_main, iterations, repeats)
    note(
        f"engine PPO, cart pole, {seeds_main} seeds over one single-threaded process per core",
        f"{split['steps_per_s']:,.0f} steps/s ({split['steps_per_s'] / many['steps_per_s']:.2f}x "
        "one multi-threaded process)",
    )
    sb3 = sb3_rate(512 if tiny else 2048 * iterations)
    if sb3 is None:
        note("Stable-Baselines3 PPO", "not installed (pip install torch==2.13.0 stable-baselines3)")
    else:
        note("Stable-Baselines3 PPO, 1 run", f"{sb3['steps_per_s']:,.0f} steps/s")
        note("ratio engine 1 seed / SB3", f"{one['steps_per_s'] / sb3['steps_per_s']:.1f}x")
        note(
            f"ratio engine {seeds_main} seeds / SB3",
            f"{many['steps_per_s'] / sb3['steps_per_s']:.1f}x",
        )
    for problem, label in (
        ((cart, "cart pole"),) if tiny else ((cart, "cart pole"), (maze, "8x8 maze"))
    ):
        ppo = engine_rate(problem, "ppo", seeds_main, iterations, repeats)
        guided = engine_rate(problem, "dt-ppo", seeds_main, iterations, repeats)
        note(
            f"DT-guided PPO time / PPO time, {label}, {seeds_main} seeds",
            f"{ppo['steps_per_s'] / guided['steps_per_s']:.3f}",
        )
    for seeds in (1,) if tiny else (1, 10, 100, 1000):
        rate = engine_rate(cart, "dt-ppo", seeds, 1, 1 if tiny or seeds == 1000 else repeats)
        note(
            f"scaling, DT-guided PPO, {seeds} seeds",
            f"{rate['steps_per_s']:,.0f} steps/s, {rate['seconds'] / seeds * 1e3:.1f} ms per "
            f"seed-iteration, compile {rate['compile_s']:.1f} s",
        )
    if tiny:
        spec = GridSpec(seeds=(0,), episodes=3, sizes=(3,), agents=("dt",))
    else:
        spec = GridSpec(seeds=tuple(range(10)), episodes=100)
    cost = grid_cost(spec)
    note(
        f"reduced paper grid ({len(spec.seeds)} seeds x {spec.episodes} episodes, "
        f"m = {min(spec.sizes)}..{max(spec.sizes)}, {len(spec.agents)} agents)",
        f"{cost['seconds']:.0f} s for {cost['env_steps']:,} env steps",
    )
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    note("peak memory (RSS)", f"{peak:,.0f} MB")
    if not tiny:
        write_results(args.out, rows)
    return 0


def write_results(path: Path, rows: list[tuple[str, str]]) -> None:
    lines = [
        "# Benchmark results",
        "",
        f"Machine: {machine()}.",
        "",
        f"Measured {time.strftime('%Y-%m-%d')} with `python -m benchmarks`: SB3 hyperparameters, "
        "best of 3 repetitions of compiled iterations (one iteration = a 2048-step rollout per "
        "seed and its PPO update).",
        "",
        "| measurement | value |",
        "|---|---|",
        *(f"| {name} | {value} |" for name, value in rows),
        "",
    ]
    marker = "## Notes"
    previous = path.read_text() if path.exists() else ""
    notes = previous[previous.index(marker) :] if marker in previous else ""
    path.write_text("\n".join(lines) + ("\n" + notes if notes else ""))
