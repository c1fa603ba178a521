"""``python -m benchmarks [--tiny]``: measure the engine side by side, write RESULTS.md.

Every ratio is measured in one invocation on the same machine (shared machines are noisy):
each timing is the best of several repetitions of an already-compiled program.
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import tempfile
import time
from pathlib import Path

import jax

from dtguided.algos.dqn import DQNConfig
from dtguided.algos.method import Runs, configure
from dtguided.algos.train import compile_iteration, init_runs, stack_runs
from dtguided.experiments.executors import available_cores
from dtguided.experiments.grid import GridSpec, default_problems, run_grid
from dtguided.experiments.output import versions
from dtguided.experiments.store import Store
from dtguided.problems import get_problem

RESULTS = Path(__file__).with_name("RESULTS.md")


class Setting:
    """A registered problem at some variants, with the one env they share."""

    def __init__(self, name: str, *variants: int) -> None:
        self.problem = get_problem(name)
        self.variants = variants or (None,)
        self.env = self.problem.env(self.variants)

    def params(self, seeds: int) -> list:
        return [self.problem.params(self.env, v, s) for v in self.variants for s in range(seeds)]


def compiled_iteration(setting: Setting, kind: str, params: list) -> tuple:
    """(compiled iteration, compile seconds, start state, stacked params) for one run per
    element of ``params``."""
    method = configure(kind, setting.problem)
    stacked = stack_runs(params)
    # Room for 10,000 episodes per run: a finished run is frozen, and should not be here.
    runs = Runs(setting.env, method, range(len(params)), params, 10_000)
    state = init_runs(runs, stacked)
    compiled, seconds = compile_iteration(setting.env, method, state, stacked)
    return compiled, seconds, state, stacked


class Program:
    """Compiled iterations of one method over ``seeds`` runs, ready to be timed."""

    def __init__(self, setting: Setting, kind: str, seeds: int, warm_steps: int = 0) -> None:
        """``warm_steps``: environment steps run before any timing (DQN's ``learning_starts``,
        before which an iteration takes no gradient step); at least one iteration."""
        self.compiled, self.compile_s, state, self.params = compiled_iteration(
            setting, kind, setting.params(seeds)
        )
        rollout = configure(kind, setting.problem).rollout_steps
        for _ in range(max(1, -(-warm_steps // rollout))):
            state = self.compiled(state, self.params)
        self.state = jax.block_until_ready(state)
        self.steps_per_iteration = rollout * seeds

    def rates(self, seconds: float, iterations: int) -> tuple[float, float]:
        """Env steps/s of ``iterations`` that took ``seconds``: compile excluded, included."""
        steps = iterations * self.steps_per_iteration
        return steps / seconds, steps / (seconds + self.compile_s)

    def seconds(self, iterations: int) -> float:
        start = time.perf_counter()
        for _ in range(iterations):
            self.state = self.compiled(self.state, self.params)
        jax.block_until_ready(self.state)
        return time.perf_counter() - start


def interleaved(programs: list[Program], iterations: int, repeats: int) -> list[float]:
    """Best-of-``repeats`` seconds of each program, the repetitions taken in turn (A B A B ...),
    so a slow spell of the machine falls on all of them alike."""
    best = [float("inf")] * len(programs)
    for _ in range(repeats):
        for i, program in enumerate(programs):
            best[i] = min(best[i], program.seconds(iterations))
    return best


def engine_rate(problem, kind: str, seeds: int, iterations: int, repeats: int) -> dict:
    """Env steps/s of ``iterations`` compiled iterations over ``seeds`` runs (compile apart)."""
    program = Program(problem, kind, seeds)
    began = time.time()
    seconds = interleaved([program], iterations, repeats)[0]
    ended = time.time()
    rate, _ = program.rates(seconds, iterations)
    return {
        "span": (began, ended, repeats * iterations * program.steps_per_iteration),
        "steps_per_s": rate,
        "seconds": seconds,
        "compile_s": program.compile_s,
    }


def maze_compiles(kind: str, seeds: int, sizes: tuple[int, ...]) -> tuple[float, float]:
    """Compile seconds of one program for every maze size (padded to the largest, as a grid
    job runs them) and of one program per size (each its own shape)."""
    padded = Setting("maze", *sizes)
    together = compiled_iteration(padded, kind, padded.params(seeds))[1]
    apart = 0.0
    for size in sizes:
        alone = Setting("maze", size)
        apart += compiled_iteration(alone, kind, alone.params(seeds))[1]
    return together, apart


def _worker_rate(args: tuple[str, int, int, int]) -> dict:
    kind, seeds, iterations, repeats = args
    return engine_rate(Setting("cartpole"), kind, seeds, iterations, repeats)


def process_rate(kind: str, seeds: int, iterations: int, repeats: int) -> dict:
    """The same work split over one single-threaded, core-pinned process per core (as
    ``--executor process`` runs grid jobs): aggregate env steps/s of the workers together."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    from dtguided.experiments.executors import pin_worker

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


class SB3Program:
    """Stable-Baselines3 PPO (defaults, one env) on gymnasium's CartPole, gravity 9.81, cap 100,
    timed like :class:`Program`: one iteration is one 2048-step rollout and its update."""

    def __init__(self) -> None:
        import gymnasium as gym
        import torch
        from stable_baselines3 import PPO

        torch.set_num_threads(1)
        env = gym.make("CartPole-v1", max_episode_steps=100)
        env.unwrapped.gravity = 9.81
        self.model = PPO("MlpPolicy", env, seed=0, device="cpu")
        self.steps_per_iteration = self.model.n_steps

    def seconds(self, iterations: int) -> float:
        start = time.perf_counter()
        self.model.learn(iterations * self.steps_per_iteration, reset_num_timesteps=True)
        return time.perf_counter() - start


class SB3DQNProgram:
    """Stable-Baselines3 DQN on gymnasium's CartPole (gravity 9.81, cap 100) with the engine
    DQN's settings, timed like :class:`Program`: one iteration is one ``train_freq``-step
    rollout and its ``gradient_steps`` (past ``learning_starts`` before any timing)."""

    def __init__(self) -> None:
        import gymnasium as gym
        import torch
        from stable_baselines3 import DQN

        from dtguided.integrations.sb3 import sb3_dqn_arguments

        torch.set_num_threads(1)
        config = DQNConfig()
        env = gym.make("CartPole-v1", max_episode_steps=100)
        env.unwrapped.gravity = 9.81
        self.model = DQN(
            "MlpPolicy",
            env,
            **sb3_dqn_arguments(config, 10 * config.exploration_steps),
            seed=0,
            device="cpu",
        )
        self.steps_per_iteration = config.train_freq
        self.model.learn(config.learning_starts + config.train_freq)

    def seconds(self, iterations: int) -> float:
        start = time.perf_counter()
        self.model.learn(iterations * self.steps_per_iteration, reset_num_timesteps=False)
        return time.perf_counter() - start


def sb3_program(kind: type = SB3Program):
    """``kind`` (:class:`SB3Program` or :class:`SB3DQNProgram`), or None without SB3."""
    try:
        return kind()
    except ImportError:
        return None


def grid_cost(spec: GridSpec) -> dict:
    """Wall time of a reduced paper grid, run as ``dtguided reproduce`` runs it."""
    import tempfile

    with tempfile.TemporaryDirectory() as folder, Store(Path(folder)) as store:
        start = time.perf_counter()
        run_grid(spec, store)
        wall = time.perf_counter() - start
        steps = int(store.cells()["env_steps"].sum())
    return {"seconds": wall, "env_steps": steps}


def train_command(seeds: int, episodes: int, workers: int, cache: Path) -> dict:
    """``dtguided train`` (PPO, cart pole) as a user runs it: a whole process, imports, compile
    and worker start included, with ``cache`` as its ``DTGUIDED_CACHE`` (compiled programs
    kept there: empty for a first run); env steps from its ``run.json``."""
    import json
    import subprocess
    import sys

    from dtguided.cache import JAX_CACHE_VARIABLE

    env = {k: v for k, v in os.environ.items() if k != JAX_CACHE_VARIABLE}
    env["DTGUIDED_CACHE"] = str(cache)
    with tempfile.TemporaryDirectory() as folder:
        command = [sys.executable, "-m", "dtguided.cli", "train", "--env", "cartpole"]
        command += ["--agent", "ppo", "--seeds", str(seeds), "--episodes", str(episodes)]
        command += ["--workers", str(workers), "--out", folder]
        start = time.perf_counter()
        finished = subprocess.run(command, capture_output=True, text=True, env=env)
        wall = time.perf_counter() - start
        if finished.returncode != 0:
            raise RuntimeError(f"{' '.join(command)} failed:\n{finished.stderr}")
        steps = sum(json.loads((Path(folder) / "run.json").read_text())["env_steps"])
    return {"seconds": wall, "steps_per_s": steps / wall}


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


def dqn_rows(cart: Setting, seeds: int, iterations: int, repeats: int, note) -> None:
    """The engine DQN at 1 and ``seeds`` seeds against SB3's DQN, and DT-guided DQN's time over
    DQN's, each set timed in turn."""
    warm = DQNConfig().learning_starts  # time gradient steps too, as SB3's side does
    one, many, sb3 = (
        Program(cart, "dqn", 1, warm),
        Program(cart, "dqn", seeds, warm),
        sb3_program(SB3DQNProgram),
    )
    timed = [one, many] if sb3 is None else [one, many, sb3]
    seconds = interleaved(timed, iterations, repeats)
    one_rate, many_rate = (
        one.rates(seconds[0], iterations)[0],
        many.rates(seconds[1], iterations)[0],
    )
    note(
        "engine DQN, cart pole, 1 seed", f"{one_rate:,.0f} steps/s (compile {one.compile_s:.1f} s)"
    )
    note(f"engine DQN, cart pole, {seeds} seeds", f"{many_rate:,.0f} steps/s")
    if sb3 is None:
        note("Stable-Baselines3 DQN", "not installed")
    else:
        sb3_rate = iterations * sb3.steps_per_iteration / seconds[2]
        note("Stable-Baselines3 DQN, 1 run", f"{sb3_rate:,.0f} steps/s")
        note("ratio engine DQN 1 seed / SB3 DQN", f"{one_rate / sb3_rate:.1f}x")
        note(f"ratio engine DQN {seeds} seeds / SB3 DQN", f"{many_rate / sb3_rate:.1f}x")
    plain, guided = interleaved(
        [Program(cart, "dqn", seeds, warm), Program(cart, "dt-dqn", seeds, warm)],
        iterations,
        2 * repeats,
    )
    note(
        f"DT-guided DQN time / DQN time, cart pole, {seeds} seeds (interleaved)",
        f"{guided / plain:.3f}",
    )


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
    cart, maze = Setting("cartpole"), Setting("maze", 8)
    rows: list[tuple[str, str]] = []

    def note(name: str, value: str) -> None:
        rows.append((name, value))
        print(f"{name}: {value}", flush=True)

    seeds_main = 4 if tiny else 100
    one, many, sb3 = Program(cart, "ppo", 1), Program(cart, "ppo", seeds_main), sb3_program()
    timed = [one, many] if sb3 is None else [one, many, sb3]
    seconds = interleaved(timed, iterations, repeats)
    (one_rate, one_with_compile), (many_rate, many_with_compile) = (
        one.rates(seconds[0], iterations),
        many.rates(seconds[1], iterations),
    )
    note(
        "engine PPO, cart pole, 1 seed",
        f"{one_rate:,.0f} steps/s "
        f"({one_with_compile:,.0f} with compile, compile {one.compile_s:.1f} s)",
    )
    note(
        f"engine PPO, cart pole, {seeds_main} seeds",
        f"{many_rate:,.0f} steps/s ({many_with_compile:,.0f} with compile)",
    )
    split = process_rate("ppo", seeds_main, iterations, repeats)
    note(
        f"engine PPO, cart pole, {seeds_main} seeds over one single-threaded process per core",
        f"{split['steps_per_s']:,.0f} steps/s ({split['steps_per_s'] / many_rate:.2f}x "
        "one multi-threaded process)",
    )
    if sb3 is None:
        note("Stable-Baselines3 PPO", "not installed (pip install torch==2.13.0 stable-baselines3)")
    else:
        sb3_rate = iterations * sb3.steps_per_iteration / seconds[2]
        note("Stable-Baselines3 PPO, 1 run", f"{sb3_rate:,.0f} steps/s")
        note("ratio engine 1 seed / SB3", f"{one_rate / sb3_rate:.1f}x")
        note(f"ratio engine {seeds_main} seeds / SB3", f"{many_rate / sb3_rate:.1f}x")
        note(
            f"ratio engine {seeds_main} seeds, one process per core / SB3",
            f"{split['steps_per_s'] / sb3_rate:.1f}x",
        )
    dqn_rows(cart, seeds_main, iterations, repeats, note)
    train_seeds, train_episodes = (4, 5) if tiny else (100, 500)
    counts = (1,) if tiny else (1, len(available_cores()))
    for workers in counts:
        with tempfile.TemporaryDirectory() as cache:
            for run in ("first run",) if tiny else ("first run", "repeated"):
                measured = train_command(train_seeds, train_episodes, workers, Path(cache))
                note(
                    f"dtguided train, PPO, cart pole, {train_seeds} seeds x {train_episodes} "
                    f"episodes, {workers} worker(s), whole process, {run}",
                    f"{measured['steps_per_s']:,.0f} steps/s ({measured['seconds']:.0f} s)"
                    + ("" if sb3 is None else f", {measured['steps_per_s'] / sb3_rate:.1f}x SB3"),
                )
    news = [("acrobot",), ("mountaincar",), ("catch",), ("fourrooms",), ("breakout",)]
    bigger = [("doorkey", 5), ("doorkey", 16), ("maze", 16), ("maze", 32)]
    for name, *variants in [] if tiny else [*news, *bigger]:
        if get_problem(name).missing() is not None:
            note(f"engine PPO, {name}", "needs the extra dtguided[gymnax]")
            continue
        rate = engine_rate(Setting(name, *variants), "ppo", seeds_main, 1, repeats)
        shown = name if not variants else f"{name} {variants[0]}x{variants[0]}"
        note(
            f"engine PPO, {shown}, {seeds_main} seeds",
            f"{rate['steps_per_s']:,.0f} steps/s (compile {rate['compile_s']:.1f} s)",
        )
    for problem, label in (
        ((cart, "cart pole"),) if tiny else ((cart, "cart pole"), (maze, "8x8 maze"))
    ):
        plain, guided = interleaved(
            [Program(problem, "ppo", seeds_main), Program(problem, "dt-ppo", seeds_main)],
            iterations,
            2 * repeats,
        )
        note(
            f"DT-guided PPO time / PPO time, {label}, {seeds_main} seeds (interleaved)",
            f"{guided / plain:.3f}",
        )
    # Tiny: the shape compiled above for DT-guided PPO / PPO, loaded from the compilation cache
    # where one is set (the suite sets one): only the rows are checked.
    for seeds in (seeds_main,) if tiny else (1, 10, 100, 1000):
        rate = engine_rate(cart, "dt-ppo", seeds, 1, 1 if tiny or seeds == 1000 else repeats)
        note(
            f"scaling, DT-guided PPO, {seeds} seeds",
            f"{rate['steps_per_s']:,.0f} steps/s, {rate['seconds'] / seeds * 1e3:.1f} ms per "
            f"seed-iteration, compile {rate['compile_s']:.1f} s",
        )
    families = ("dt", "ppo") if tiny else cart.problem.grid_methods
    for kind in families:
        seconds = compiled_iteration(cart, kind, cart.params(seeds_main))[1]
        note(f"compile, {kind} iteration, cart pole, {seeds_main} seeds", f"{seconds:.1f} s")
    sizes = (3, 4) if tiny else maze.problem.variants.grid
    kind = "dt" if tiny else "ppo"  # tiny: the cheapest program to compile, three times
    together, apart = maze_compiles(kind, seeds_main, sizes)
    note(
        f"compile, {kind} iteration, mazes m = {min(sizes)}..{max(sizes)} x {seeds_main} seeds",
        f"{together:.1f} s for one program of all sizes (how a grid job runs them); "
        f"{apart:.1f} s for one program per size",
    )
    if tiny:
        spec = GridSpec(seeds=(0,), episodes=3, problems={"maze": (3,)}, methods=("dt",))
    else:
        spec = GridSpec(
            seeds=tuple(range(10)), episodes=100, problems=default_problems(("cartpole", "maze"))
        )
    cost = grid_cost(spec)
    sizes = spec.problems.get("maze", ())
    note(
        f"reduced paper grid ({len(spec.seeds)} seeds x {spec.episodes} episodes, "
        f"m = {min(sizes)}..{max(sizes)}, the paper's methods)",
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
        "seed and its PPO update), taken in turn (A B A B) for the rows that are compared.",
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
