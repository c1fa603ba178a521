"""Every way of injecting the utility, head to head, on the paper's problems and the beyond
study's (``results/injection/README.md``)."""

from __future__ import annotations

from dtguided.analysis import figures
from dtguided.analysis.report import Section, interaction_table, problems_of, rliable_section
from dtguided.experiments.grid import PAPER_PROBLEMS, default_problems
from dtguided.problems.problem import SEPARATOR
from dtguided.studies.beyond import beyond_cells
from dtguided.studies.study import Study, register_study, restricted

#: The other ways to inject the utility, beside DT-guided PPO (``docs/methods.md``).
ALTERNATIVES = ("pbrs-ppo", "hurl-ppo", "jsrl-ppo", "kl-ppo", "mask-ppo", "bc-dt-ppo")
#: The references and every way to inject the utility; each runs where its ``check`` accepts
#: the problem.
METHODS = ("dt", "ppo", "dt-ppo", *ALTERNATIVES)


class InjectionStudy(Study):
    name = "injection"
    summary = (
        "every way of injecting the utility (PBRS, HuRL, JSRL, KL, masking, cloning the DT "
        "agent, DT guidance) on the paper's problems and the beyond study's "
        "(results/injection/README.md)"
    )

    def cells(self, scale, problems, variants):
        chosen = default_problems(PAPER_PROBLEMS, scale)
        beyond, episodes = beyond_cells(scale == "quick")
        for name, extra in beyond.items():
            chosen[name] = tuple(dict.fromkeys((*chosen.get(name, ()), *extra)))
        return restricted(chosen, problems, scale), episodes

    def methods(self, scale):
        return METHODS

    def sections(self, cells, evaluations, preset, folder):
        """At equal interaction, per problem where an injection method ran: returns within
        shares of the step budget, the curves against environment steps, and rliable's
        aggregates on that axis. The episode axis leaves out a warm start's steps, which
        flatters the warm starts."""
        del evaluations
        true_utility = [c for c in cells if c.preset == preset and SEPARATOR not in c.problem]
        ours = [c for c in true_utility if c.method in ALTERNATIVES]
        section = Section(f"Returns at equal interaction ({preset})")
        for problem in problems_of(ours):
            table = interaction_table(cells, problem, preset)
            if table is not None:
                section.tables.append(table)
            paths = figures.learning_curves(cells, folder, problem, preset, steps=True)
            section.figures += [path for path in paths if path.suffix == ".png"]
        if section.figures:
            section.text.append(
                "Figures: the learning curves against the environment steps used, a warm "
                "start's counted before its first episode, up to the steps every learning "
                "run of the panel reached (a curve starts once every run has ended an episode, "
                "and ends where its shortest run does: the DT agent's runs are shorter)."
            )
        studied = [c for c in true_utility if c.problem in problems_of(ours)]
        aggregates = rliable_section(studied, preset, folder, equal_interaction=True)
        sections = [section] if section.tables or section.figures else []
        return sections + ([aggregates] if aggregates is not None and aggregates.tables else [])


register_study(InjectionStudy())
