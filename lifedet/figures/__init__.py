"""Every figure lifedet draws, in one colour scheme (`colours`: an action is drawn in the colour
of its role in the report, the experiments, the study and the CPD plot alike).

Two outputs: SVG text inlined in the validation report (`*_svg`, rendered by `svg` in the
report's fixed `style`) and figure files (`plot_*`, written by `files`: .svg or .png). Both are
byte-identical across runs. Modules by what they draw: `actions` (action maps, the policy
diff), `alpha` (alpha vectors), `network` (the Bayesian network, its CPDs), `likelihoods`
(what each instrument's outcome says), `abstraction` (the verifier's cells), `pareto` (the
experiments' trade-offs), `study` (a robustness study's panels). Every function takes plain
data; matplotlib is imported only when a figure is drawn.
"""
from __future__ import annotations

from lifedet.figures.abstraction import abstraction_svg
from lifedet.figures.actions import action_diff, action_diff_svg, action_map_svg, plot_action_maps
from lifedet.figures.alpha import alpha_vectors_svg, plot_alpha_vectors
from lifedet.figures.colours import class_colour, model_colours, policy_colours, role_colours
from lifedet.figures.files import check_figure_path
from lifedet.figures.likelihoods import likelihood_ratio_svg
from lifedet.figures.network import network_layout, network_svg, plot_cpds
from lifedet.figures.pareto import pareto_front, plot_pareto, plot_throughput
from lifedet.figures.study import plot_failure_rates, plot_histograms, study_failures_svg, study_rates_svg

__all__ = ["abstraction_svg", "action_diff", "action_diff_svg", "action_map_svg", "alpha_vectors_svg",
           "check_figure_path", "class_colour", "likelihood_ratio_svg", "model_colours", "network_layout",
           "network_svg", "pareto_front", "plot_action_maps", "plot_alpha_vectors", "plot_cpds",
           "plot_failure_rates", "plot_histograms", "plot_pareto", "plot_throughput", "policy_colours",
           "role_colours", "study_failures_svg", "study_rates_svg"]
