"""What the commands share: argument types, the grid's options, one-line errors and warnings,
and progress."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path

from dtguided.algos.method import method_names, split_arm
from dtguided.algos.presets import PRESETS
from dtguided.experiments.grid import SCALES
from dtguided.problems.problem import Problem, problem_names

#: The main job's folder (``reproduce``'s default, ``runs/STUDY-SCALE``, for the paper's study
#: at the quick scale): ``export``'s default store.
DEFAULT_OUT = Path("runs") / "paper-quick"


def bounded(kind: Callable, check: Callable, rule: str) -> Callable:
    def parse(text: str):
        value = kind(text)
        if not check(value):
            raise argparse.ArgumentTypeError(f"must be {rule}, got {value}")
        return value

    return parse


positive_int = bounded(int, lambda v: v >= 1, ">= 1")


nonnegative_int = bounded(int, lambda v: v >= 0, ">= 0")


unit_weight = bounded(float, lambda v: 0 <= v <= 1, "in [0, 1]")


def variant_of(problem: Problem) -> Callable[[str], int]:
    def parse(text: str) -> int:
        try:
            return problem.variants.check(int(text))
        except ValueError as error:
            raise argparse.ArgumentTypeError(str(error)) from None

    return parse


def names_of(known: Callable[[], tuple[str, ...]], what: str) -> Callable[[str], tuple[str, ...]]:
    def parse(text: str) -> tuple[str, ...]:
        names = tuple(n for n in text.split(",") if n)
        if not names:
            raise argparse.ArgumentTypeError(f"expected comma-separated {what} names; got {text!r}")
        for name in names:
            if name not in known():
                raise argparse.ArgumentTypeError(
                    f"unknown {what} {name!r}; expected some of {','.join(known())}"
                )
        return names

    return parse


def method_names_of(text: str) -> tuple[str, ...]:
    """Registered methods, or arms of them (``dt-ppo+current``: the study checks its own)."""
    names = tuple(n for n in text.split(",") if n)
    names_of(method_names, "method")(",".join(split_arm(n)[0] for n in names) or text)
    return names


def problem_name(text: str) -> str:
    """A registered problem's name (for ``train``, whose corruption has flags of its own)."""
    if text not in problem_names():
        raise argparse.ArgumentTypeError(
            f"unknown problem {text!r}; expected one of {', '.join(problem_names())} (a problem "
            "of your own: load its module first, dtguided --plugin FILE train --env NAME)"
        )
    return text


def problem_names_of(text: str) -> tuple[str, ...]:
    """Registered problems, or registered ones with a corrupted utility (``maze+inverted@1``)."""
    from dtguided.problems import get_problem

    try:  # by their own names: cartpole+inverted@1.0 is cartpole+inverted@1
        names = tuple(get_problem(n).name for n in text.split(",") if n)
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None
    if not names:
        raise argparse.ArgumentTypeError(f"expected comma-separated problem names; got {text!r}")
    return names


def variant_spec(text: str) -> tuple[str, tuple[int, ...]]:
    from dtguided.experiments.grid import parse_variants

    name, _, spec = text.partition("=")
    try:
        return name, parse_variants(spec)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected NAME=VARIANTS like maze=3-8 or maze=3,5; got {text!r}"
        ) from None


def sizes(text: str) -> tuple[int, ...]:
    from dtguided.experiments.grid import parse_variants

    try:
        return parse_variants(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected sizes like 3-8 or 3,5; got {text!r}") from None


def add_checkpoints_option(command) -> None:
    command.add_argument(
        "--checkpoints",
        type=positive_int,
        metavar="K",
        help="keep each run's network every K episodes too (and the one it starts from), "
        "not only the final one",
    )


def add_grid_options(command, scale_default: str | None = "quick") -> None:
    """The options that choose a grid's cells (reproduce's, and status's)."""
    from dtguided.studies import get_study, study_names

    command.add_argument(
        "--scale",
        choices=SCALES,
        default=scale_default,
        help="quick (reproduce's default): 4 seeds, 100 episodes, m = 3 and 5; full: the "
        "paper's 100 seeds, 500 episodes, m = 3..8",
    )
    command.add_argument(
        "--study",
        choices=study_names(),
        help="; ".join(f"{name}: {get_study(name).summary}" for name in study_names())
        + " (default paper)",
    )
    command.add_argument(
        "--preset",
        choices=(*PRESETS, "both"),
        help="paper (default), original-code, or both",
    )
    command.add_argument("--seeds", type=positive_int, metavar="N", help="override the scale's")
    command.add_argument(
        "--episodes", type=positive_int, metavar="E", help="override the scale's episodes per run"
    )
    command.add_argument(
        "--problems",
        type=problem_names_of,
        metavar="NAMES",
        help=f"comma-separated problems (default cartpole,maze; registered: "
        f"{','.join(problem_names())}); NAME+KIND@LEVEL: NAME with its utility corrupted, "
        "e.g. cartpole+inverted@1 (docs/robustness.md)",
    )
    command.add_argument(
        "--variants",
        type=variant_spec,
        action="append",
        metavar="NAME=VARIANTS",
        help="a problem's variants, e.g. maze=3-8 (repeatable; default: the scale's)",
    )
    command.add_argument(
        "--sizes",
        type=sizes,
        metavar="SIZES",
        help="maze sizes: the same as --variants maze=SIZES",
    )
    command.add_argument(
        "--agents",
        type=method_names_of,
        metavar="METHODS",
        help=f"comma-separated subset of {','.join(method_names())}, or of the study's arms "
        "(METHOD+ARM, e.g. dt-ppo+current: 'dtguided list')",
    )


def add_executor_options(reproduce) -> None:
    reproduce.add_argument(
        "--executor",
        choices=("local", "process", "ray"),
        default="local",
        help="local (default): every job in this process; process: a pool of worker processes, "
        "one per core, single-threaded (the same numbers, faster: benchmarks/RESULTS.md); "
        "ray: Ray tasks on a local "
        "instance or the cluster at --address (pip install 'dtguided[ray]')",
    )
    reproduce.add_argument(
        "--address",
        metavar="ADDR",
        help="Ray cluster to join, e.g. auto or ray://host:10001 (default: start a local one)",
    )
    reproduce.add_argument(
        "--retries",
        type=nonnegative_int,
        default=2,
        metavar="N",
        help="Ray: times a failed or lost job is run again before it is reported (default 2)",
    )
    reproduce.add_argument(
        "--workers",
        type=positive_int,
        metavar="N",
        help="worker processes for --executor process (default: one per core)",
    )


def chosen_variants(args: argparse.Namespace) -> dict[str, tuple[int, ...]]:
    """``--variants NAME=VARIANTS`` (repeatable) and ``--sizes`` (the maze's) as one mapping."""
    variants = dict(args.variants or [])
    if args.sizes is not None:
        variants["maze"] = args.sizes
    return variants


def checked_variants(args: argparse.Namespace) -> dict[str, tuple[int, ...]]:
    """:func:`chosen_variants`, each of a known problem with variants and in its range
    (ValueError otherwise)."""
    from dtguided.problems import get_problem

    variants = chosen_variants(args)
    for name, chosen in variants.items():
        problem = get_problem(name)
        for variant in chosen:
            problem.check_variant(variant)
    return variants


def grid_spec(args: argparse.Namespace):
    from dtguided.studies import get_study

    presets = PRESETS if args.preset == "both" else (args.preset or "paper",)
    return get_study(args.study or "paper").spec(
        args.scale or "full",
        args.seeds,
        args.episodes,
        args.problems,
        chosen_variants(args),
        args.agents,
        presets,
    )


def executor_of(args: argparse.Namespace, parser: argparse.ArgumentParser):
    from dtguided.experiments.executors import ProcessExecutor, RayExecutor

    if args.executor == "process":
        return ProcessExecutor(args.workers)
    if args.executor == "ray":
        try:
            import ray  # noqa: F401 (checked here for a clear message)
        except ImportError:
            parser.error("--executor ray needs Ray: pip install 'dtguided[ray]'")
        return RayExecutor(args.address, args.retries)
    return None


def fail(parser: argparse.ArgumentParser, message: str) -> None:
    """Exit 2 with a one-line error and no usage block: bad input that is not a bad flag (a
    utility that fails, a store that cannot take the grid)."""
    print(f"{parser.prog}: error: {message}", file=sys.stderr)
    sys.exit(2)


def warn(text: str) -> None:
    print(f"warning: {text}", file=sys.stderr, flush=True)


class GridProgress:
    """A bar for the grid's cells (``cells``) and one per chunk in flight, on a terminal;
    written to a file or a pipe, plain lines instead (a chunk's every tenth of its episodes,
    the grid's every cell), with no cursor codes to leave remnants."""

    def __init__(self, total: int, cells: bool = True, stream=None):
        from tqdm import tqdm

        self.tqdm, self.stream = tqdm, stream or sys.stderr
        self.plain = not self.stream.isatty()
        self.total, self.finished = total, 0
        shows = cells and not self.plain
        self.grid = tqdm(total=total, unit="cell", desc="grid", file=self.stream) if shows else None
        self.jobs: dict[str, object] = {}
        self.shown: dict[str, int] = {}  # plain lines: the last tenth printed per chunk

    def on_cell(self, key, ran: bool) -> None:
        self.finished += 1
        done = f" [{self.finished}/{self.total}]" if self.plain else ""
        print(f"{'stored' if ran else 'already stored'}: {key.name}{done}", flush=True)
        if self.grid is not None:
            self.grid.update(1)

    def on_stale(self, kept: bool):
        def report(key, changes: list[str]) -> None:
            action = (
                "kept (--keep-stale)"
                if kept
                else "rerunning (its runs, networks and evaluations are replaced)"
            )
            print(f"stale: {key.name}: {'; '.join(changes)}; {action}", flush=True)

        return report

    def progress(self, name: str, done: int, episodes: int) -> None:
        """A bar per chunk in flight (``name`` its label), closed when it is done."""
        if self.plain:
            tenth = 10 * done // episodes
            if tenth > self.shown.get(name, 0):
                self.shown[name] = tenth
                print(f"{name}: {done}/{episodes} episodes", file=self.stream, flush=True)
            return
        if name not in self.jobs:
            self.jobs[name] = self.tqdm(
                total=episodes,
                unit="ep",
                desc=name,
                leave=False,
                position=len(self.jobs) + 1,
                file=self.stream,
            )
        self.jobs[name].update(done - self.jobs[name].n)
        if done >= episodes:
            self.jobs.pop(name).close()

    def close(self) -> None:
        for bar in self.jobs.values():
            bar.close()
        self.jobs.clear()
        if self.grid is not None:
            self.grid.close()
