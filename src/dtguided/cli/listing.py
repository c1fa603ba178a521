"""``dtguided list``: the registered problems, methods and studies."""

from __future__ import annotations

import argparse

from dtguided.algos.method import get_method, method_names
from dtguided.problems.problem import get_problem, problem_names


def list_registered(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    print("problems:")
    for name in problem_names():
        problem = get_problem(name)
        variants = problem.variants
        shown = (
            ""
            if variants is None
            else f"  {variants.name} {variants.low}..{variants.high} ({variants.flag}, "
            f"default {variants.default}, grid {','.join(map(str, variants.grid))})"
        )
        missing = problem.missing()
        if missing is not None:
            shown += f"  (unavailable: {missing})"
        print(f"  {name:<12} {problem.label}{shown}")
        print(f"  {'':<12} utilities: {', '.join(problem.utilities())}")
    print("methods:")
    for name in method_names():
        method = get_method(name)
        print(f"  {name:<12} {method.label}: {method.summary}")
    from dtguided.studies import get_study, study_names

    print("studies (reproduce --study NAME):")
    for name in study_names():
        study = get_study(name)
        print(f"  {name:<12} {study.summary}")
        arms = study.arms("full")
        if arms:
            shown = ", ".join(arms) if len(arms) <= 12 else f"{', '.join(list(arms)[:3])}, ..."
            print(f"  {'':<12} arms ({len(arms)}): {shown}")
    return 0
