"""Ask Cyclone DDS itself whether it accepts CYCLONEDDS_URI, before any process of a run starts.

Cyclone reads its configuration when the first participant of a process is created; a
mistyped interface name, a wrong root element or an unknown element make that creation fail
with only "DDS_RETCODE_ERROR" (the reason goes to stderr). `cyclone_refusal(env)` creates one
participant in a short-lived child process (`python -m vshp_ros.transport.dds.config_check`)
with the given environment, so the checking process loads no DDS library and prints none of
Cyclone's lines, and returns Cyclone's own reason in one line, or None when it accepts.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys

#: the check's longest wait: importing cyclonedds and creating a participant take about 0.5 s
CHECK_TIMEOUT_S = 20.0
OK = "VSHP_CYCLONE_OK"
#: Cyclone's log prefix: "<epoch s> [<domain>]   <thread>: "
_PREFIX = re.compile(r"^\s*\d+\.\d+\s+\[\S*\]\s+[^:]*:\s*")


def cyclone_refusal(env: dict[str, str] | None = None, domain_id: int = 0) -> str | None:
    """None if Cyclone DDS creates a participant on `domain_id` with `env` (default: this
    process's environment), else Cyclone's reason in one line (at most about 300 characters)."""
    env = dict(os.environ if env is None else env)
    try:
        res = subprocess.run([sys.executable, "-m", __name__, str(domain_id)], env=env, capture_output=True,
                             text=True, timeout=CHECK_TIMEOUT_S, stdin=subprocess.DEVNULL)
    except subprocess.TimeoutExpired:
        return f"creating a Cyclone DDS participant took more than {CHECK_TIMEOUT_S:.0f} s"
    if res.returncode == 0 and OK in res.stdout:
        return None
    reasons = [_PREFIX.sub("", ln).strip() for ln in res.stderr.splitlines() if ln.strip()]
    # Cyclone's own lines first (config: ..., "lo0: does not match ..."), then the exception
    cyclone = [r for r in reasons if not r.startswith(("Traceback", "File ", "VSHP_CYCLONE_ERROR"))
               and "Occurred upon initialisation" not in r]
    exc = [r.removeprefix("VSHP_CYCLONE_ERROR ") for r in reasons if r.startswith("VSHP_CYCLONE_ERROR")]
    text = "; ".join(dict.fromkeys(cyclone[:3] or exc[:1] or [f"exit status {res.returncode}"]))
    return text if len(text) <= 300 else text[:300] + "..."


def main(argv: list[str]) -> int:
    domain_id = int(argv[0]) if argv else 0
    try:
        from cyclonedds.domain import DomainParticipant

        dp = DomainParticipant(domain_id)
        del dp
    except Exception as err:  # DDSException, or cyclonedds missing: the reason for the parent
        print(f"VSHP_CYCLONE_ERROR {type(err).__name__}: {err}", file=sys.stderr)
        return 1
    print(OK)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
