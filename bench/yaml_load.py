"""How long the one YAML reader (config.read_yaml, with its limits) takes on realistic and on
hostile files (issue 17, item 1), in this process.

    .venv/bin/python bench/yaml_load.py

Prints, per file: its size and the milliseconds (best of --repeat) that load_scenario, or
read_yaml for a file it refuses, takes: every shipped scenario, the whole config/ folder,
a scenario with the largest number of events accepted (MAX_EVENTS), one just under the
size limit, and the hostile ones (an alias bomb, deep nesting, a 100 MB file), which are refused.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from vshp_ros.config import MAX_YAML_BYTES, Config, ConfigError, list_scenarios, load_scenario, scenario_path
from vshp_ros.paths import config_dir
from vshp_ros.settings.base import SettingsError
from vshp_ros.settings.scenario import MAX_EVENTS

HEAD = "description: bench\nduration_s: 1.0\ncontroller: none\n"


def events(n: int) -> str:
    return HEAD + "events:\n" + "".join(
        f"  - {{t_s: {i * 1e-4:.4f}, kind: load_step, target: bus7, value_mw: 1.0, fraction: 0.0}}\n"
        for i in range(n))


def best_ms(fn, repeat: int) -> tuple[float, str]:
    best, outcome = float("inf"), "loaded"
    for _ in range(repeat):
        start = time.perf_counter()
        try:
            fn()
        except (ConfigError, SettingsError) as err:
            outcome = "refused: " + str(err).split(": ", 1)[-1][:60]
        best = min(best, time.perf_counter() - start)
    return best * 1e3, outcome


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    rows: list[tuple[str, int, float, str]] = []
    for name in list_scenarios():
        path = scenario_path(name)
        ms, what = best_ms(lambda name=name: load_scenario(name), args.repeat)
        rows.append((f"scenario {name}", path.stat().st_size, ms, what))
    ms, what = best_ms(Config.load, args.repeat)
    rows.append(("config/ (every parameter file)", sum(p.stat().st_size for p in config_dir().glob("*.yaml")),
                 ms, what))
    with tempfile.TemporaryDirectory() as tmp:
        made = {
            f"{MAX_EVENTS} events (the limit)": events(MAX_EVENTS),
            f"{MAX_EVENTS + 1} events": events(MAX_EVENTS + 1),
            "just under the size limit": HEAD + "# " + "x" * (MAX_YAML_BYTES - len(HEAD) - 10) + "\n",
            "alias bomb (9^9 strings)": HEAD.replace("bench", "[&a [lol,lol,lol,lol,lol,lol,lol,lol,lol], "
                                                    + ", ".join(f"&{b} [" + ",".join([f"*{a}"] * 9) + "]"
                                                                for a, b in zip("abcdefgh", "bcdefghi",
                                                                                strict=True)) + "]"),
            "nested 100000 deep": HEAD + "parameters: " + "[" * 100_000 + "]" * 100_000 + "\n",
        }
        for label, text in made.items():
            path = Path(tmp) / "s.yaml"
            path.write_text(text)
            ms, what = best_ms(lambda path=path: load_scenario(str(path)), args.repeat)
            rows.append((label, len(text.encode()), ms, what))
        big = Path(tmp) / "big.yaml"
        with big.open("w") as f:
            f.write(HEAD)
            f.seek(100 * 10**6)
            f.write("\n")
        ms, what = best_ms(lambda: load_scenario(str(big)), args.repeat)
        rows.append(("100 MB file", big.stat().st_size, ms, what))
    print(f"{'file':40s} {'bytes':>11s} {'ms':>9s}  outcome")
    for label, size, ms, what in rows:
        print(f"{label:40s} {size:11d} {ms:9.1f}  {what}")


if __name__ == "__main__":
    main()
