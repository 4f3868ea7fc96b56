"""The environment of the dds transport, checked before any process starts (no DDS library
is loaded here; Cyclone itself judges the configuration in a child, config_check.py):
CYCLONEDDS_URI and ROS_DOMAIN_ID."""

from __future__ import annotations

import os
import re
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

from ...errors import InputError


def _clip(text: str, limit: int = 100) -> str:
    return text if len(text) <= limit else f"{text[:limit]}... ({len(text)} characters)"


def check_cyclonedds_uri(env: dict[str, str] | None = None, ask_cyclone: bool = True) -> None:
    """CYCLONEDDS_URI, if set, is inline XML or a list of files (`file://PATH` or PATH) that
    exist and parse as XML, and (`ask_cyclone`) Cyclone DDS creates a participant with it in a
    short-lived child process (dds/config_check.py); ROS_DOMAIN_ID, if set, is a DDS domain id
    (0-232). Raises InputError naming the variable and Cyclone's reason (a mistyped interface,
    an unknown element), so that no process is started with a config Cyclone would reject (it
    says only "DDS_RETCODE_ERROR")."""
    env = os.environ if env is None else env
    domain = env.get("ROS_DOMAIN_ID", "").strip()
    if domain and not (domain.isdigit() and 0 <= int(domain) <= 232):
        raise InputError(f"ROS_DOMAIN_ID={domain}: not a DDS domain id (an integer 0-232)")
    uri = env.get("CYCLONEDDS_URI")
    if uri is None:
        return
    text = uri.strip()
    if not text:
        raise InputError("CYCLONEDDS_URI is set but empty; unset it or point it at a Cyclone DDS XML file, "
                         "e.g. file://$PWD/config/cyclonedds-loopback.xml")
    if text.startswith("<"):
        # Cyclone takes a fragment too (`<General>...</General><Tracing>...</Tracing>`, no root)
        body = re.sub(r"^<\?xml[^>]*\?>", "", text)
        try:
            ET.fromstring(f"<fragment>{body}</fragment>")
        except ET.ParseError as err:
            raise InputError(f"CYCLONEDDS_URI: the inline XML does not parse: {err}") from None
        _ask_cyclone(env, uri, domain, ask_cyclone)
        return
    for item in (p.strip() for p in text.split(",")):
        if not item:
            continue
        path = Path(item[len("file://"):] if item.startswith("file://") else item)
        if not path.is_file():
            raise InputError(f"CYCLONEDDS_URI={_clip(uri)}: {path} is not a file")
        if path.stat().st_size > 1_000_000:  # parsing a huge file would take its size in memory
            raise InputError(f"CYCLONEDDS_URI={_clip(uri)}: {path} is larger than 1 MB; a Cyclone DDS "
                             "configuration is a few kB")
        try:
            ET.parse(path)
        except (ET.ParseError, OSError) as err:
            raise InputError(f"CYCLONEDDS_URI={_clip(uri)}: {path} is not valid XML: {err}") from None
    _ask_cyclone(env, uri, domain, ask_cyclone)


def _ask_cyclone(env: Any, uri: str, domain: str, ask: bool) -> None:
    if not ask:
        return
    from .config_check import cyclone_refusal

    reason = cyclone_refusal(dict(env), int(domain) if domain else 0)
    if reason:
        raise InputError(f"CYCLONEDDS_URI={_clip(uri)}: Cyclone DDS refuses this configuration: {reason}")
