"""`vshp results BAG --out DIR`: timeseries.csv, metrics.json and the plots of any bag of a
run (a `vshp run` bag, a `vshp record` or hand-started recorder's, or one `ros2 bag record`
made), in one streaming pass (results.stream_bag): memory does not grow with the bag.

What the bag does not say is taken from around it: the namespace from the bag's custom data
or its topics (/NS/plant/state); the hard limits from the run folder the bag sits in
(params.yaml of a distributed run, the scenario named in its metrics.json or run.json), or
what the recorder noted in the bag (the scenario and parameters of the run spec), else
from config/ with --scenario (or, failing that, a scenario of the controller the topics show,
said on stderr).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from .errors import InputError
from .nodes import base as topics


def _namespace_of(wire_counts: dict[str, int], noted: str | None) -> str | None:
    if noted:
        return noted
    suffix = topics.STATE[len(topics.NS):]  # /plant/state
    prefixes = sorted({t[: -len(suffix)] for t in wire_counts if t.endswith(suffix) and t != suffix})
    if len(prefixes) > 1:
        raise InputError(f"the bag holds the plant state of several runs ({', '.join(p + suffix for p in prefixes)}); "
                         "choose one with --namespace")
    return prefixes[0] if prefixes else None


def _scenario_of_folder(folder: Path) -> str | None:
    """The scenario a run folder names (metrics.json, failure.json or run.json), if any."""
    for name in ("metrics.json", "run.json"):
        try:
            data = json.loads((folder / name).read_text())
        except (OSError, ValueError):
            continue
        if isinstance(data, dict):
            for holder in (data, data.get("request"), data.get("run")):
                if isinstance(holder, dict) and isinstance(holder.get("scenario"), str):
                    return holder["scenario"]
    return None


def _default_scenario(controller: str) -> str:
    from .config import list_scenarios, load_scenario

    for name in list_scenarios():
        sc = load_scenario(name)
        if sc.controller == controller and not sc.parameters:
            return name
    return list_scenarios()[0]


def limits_for(bag: Path, produced: set[str], scenario: str | None, overrides: dict[str, Any],
               noted: dict[str, str]) -> tuple[dict[str, float], str, str]:
    """(hard limits, scenario, where the parameters came from)."""
    from .config import Config, ConfigError, resolve
    from .nodes.registry import create_nodes
    from .orchestrator import hard_limits
    from .settings.base import SettingsError

    folder = bag.absolute().parent
    origin = "config/"
    name = scenario or noted.get("vshp_ros.scenario") or _scenario_of_folder(folder)
    if name is None:
        controller = "mpc" if topics.MPC_DIAGNOSTICS in produced else "pid"
        name = _default_scenario(controller)
        origin = f"config/ (no scenario named by the bag or its folder: {name}, a {controller} scenario)"
    try:
        sc, cfg = resolve(name, overrides)
        params = folder / "params.yaml"
        if scenario is None and (params.is_file() or "vshp_ros.parameters" in noted):
            # the run's own parameters, as it ran: its folder's params.yaml, else the bag's note
            if params.is_file():
                cfg, origin = Config(), str(params)
                cfg.add_file(params)
            else:
                origin = f"{bag} (the parameters the recorder noted)"
                cfg = Config(sections=json.loads(noted["vshp_ros.parameters"]),
                             origins={}, source=origin)
            for key, value in overrides.items():
                cfg.set(key, value, "--set")
        nodes = create_nodes(cfg, sc)
    except (ConfigError, SettingsError) as err:
        raise InputError(str(err)) from None
    return hard_limits(cfg, nodes), name, origin


def results_from_bag(bag: Path, out: Path, scenario: str | None = None, overrides: dict[str, Any] | None = None,
                     namespace: str | None = None, plots: bool = True, overwrite: bool = False) -> dict[str, Any]:
    """Write out/timeseries.csv, out/metrics.json and out/plots/ from `bag`; the metrics."""
    from .bag import BagError, custom_data, message_counts
    from .nodes.base import canonical_topic, normalize_namespace, topic_name
    from .results import ResultStream, stream_bag, write_metrics

    bag, out = Path(bag), Path(out)
    try:
        wire = message_counts(bag)
        noted = custom_data(bag)
    except BagError as err:
        raise InputError(str(err)) from None
    ns = namespace or _namespace_of(wire, noted.get("vshp_ros.namespace"))
    normalize_namespace(ns)
    counts = {canonical_topic(t, ns): n for t, n in wire.items()}
    if not counts.get(topics.STATE):
        raise InputError(f"{bag}: no messages on {topic_name(topics.STATE, ns)}, so no run to tabulate "
                         f"(topics: {', '.join(sorted(wire)) or 'none'})")
    produced = {t for t, n in counts.items() if n}
    limits, name, origin = limits_for(bag, produced, scenario, overrides or {}, noted)
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out}: is a file, not a folder")
    taken = [f for f in ("timeseries.csv", "metrics.json") if (out / f).exists()]
    if taken and not overwrite:
        raise InputError(f"--out {out}: already holds {', '.join(taken)}; pass --overwrite or choose another --out")
    out.mkdir(parents=True, exist_ok=True)
    tmp_csv = out / f".timeseries.csv.{os.getpid()}.tmp"
    try:
        stream = ResultStream(limits, produced, tmp_csv)
        try:
            stream_bag(bag, stream, namespace=ns)
        except BagError as err:
            raise InputError(str(err)) from None
        finally:
            stream.close()
        metrics = stream.metrics()
        metrics.update(scenario=name, bag=str(bag), namespace=normalize_namespace(ns), parameters_from=origin,
                       messages={t: n for t, n in sorted(counts.items())})
        if counts.get("/diagnostics"):  # every node's /diagnostics, per status (transport/diagnostics.py)
            from .bag import diagnostics_summary

            try:
                metrics["diagnostics"] = diagnostics_summary(bag)
            except BagError as err:
                raise InputError(str(err)) from None
        os.replace(tmp_csv, out / "timeseries.csv")
    finally:
        tmp_csv.unlink(missing_ok=True)
    write_metrics(metrics, out / "metrics.json")
    if plots:
        from .plots import plot_run

        plot_run(out / "timeseries.csv", out / "plots", f"{name}: {bag}")
    return metrics
