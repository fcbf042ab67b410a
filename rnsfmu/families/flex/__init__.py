"""The flexible-base family (docs/flexible-base.md): the paper's 3R arm on a base held by springs and dampers.

``study`` (scenarios ``[scenarios.flex-*]`` with ``family = "flex"``, the reference simulation, the figures),
``system`` (the SSP system) and ``report`` (its report table and figures); its FMUs are
``rnsfmu.fmu.flex_models``'. ``FAMILY`` delegates to them; its ``--set`` names are the planar ones plus the base's
springs and the laws' flexible-base options.
"""
from __future__ import annotations

from ...family import Family
from ...fmu.flex_models import flex_specs
from ..planar.study import compute_metrics as planar_metrics
from ...scenarios import load_scenario
from ...settable import Settable, text
from .. import planar
from . import report, study, system


class Flex(Family):
    name = "flex"
    title = "flexible base (the paper's 3R arm on springs)"
    by_name = True
    modules = ("rnsfmu.families.flex.study", "rnsfmu.families.flex.system", "rnsfmu.families.flex.report")
    analysis_refusal = ("is on the flexible base: the linear analysis is of the fixed-base planar studies' sampled "
                        "loop; run it on a planar scenario")

    def resolve(self, name, raw, overrides):
        return study.resolve_flex(name, raw, overrides)

    def settable(self, scenario):
        extra = [Settable(g, name, text(v), unit, what) for g, name, v, unit, what in study.flex_settable(scenario)]
        return planar.settable(scenario, extra)

    def fmu_specs(self, scenario):
        return flex_specs()

    def pack(self, scenario, fmu_dir, out_dir):
        return system.build_flex_ssp(scenario, fmu_dir, out_dir)

    def reference(self, scenario, delay=None, progress=True):
        return study.simulate(scenario, delay=delay, progress=progress)

    def table(self, raw, scenario=None):
        return system.table(raw)

    def metrics(self, table, scenario=None):
        if scenario is None:           # a bare .ssp's run: the planar figures (its Table has the planar columns)
            return planar_metrics(table)
        return study.compute_metrics(table, scenario)

    def recognizes(self, raw):
        return system.is_flex(raw)

    def report_scenarios(self, name, overrides, periods=None):
        return {name: load_scenario(name, **overrides)}

    def format_table(self, runs, engine):
        return report.format_flex_table(runs, engine)

    def plot(self, runs, out_dir):
        return report.plot_flex(runs, out_dir)


FAMILY = Flex()
