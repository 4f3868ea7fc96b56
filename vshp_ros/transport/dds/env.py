"""The environment of the dds transport, checked before any process starts (no DDS library
is loaded here): CYCLONEDDS_URI and ROS_DOMAIN_ID."""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from pathlib import Path

from ...errors import InputError


def check_cyclonedds_uri(env: dict[str, str] | None = None) -> None:
    """CYCLONEDDS_URI, if set, is inline XML or a list of files (`file://PATH` or PATH) that
    exist and parse as XML; ROS_DOMAIN_ID, if set, is a DDS domain id (0-232). Raises
    InputError naming the variable, so that no process is started with a config Cyclone would
    reject (it says only "DDS_RETCODE_ERROR")."""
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
        try:
            ET.fromstring(text)
        except ET.ParseError as err:
            raise InputError(f"CYCLONEDDS_URI: the inline XML does not parse: {err}") from None
        return
    for item in (p.strip() for p in text.split(",")):
        if not item:
            continue
        path = Path(item[len("file://"):] if item.startswith("file://") else item)
        if not path.is_file():
            raise InputError(f"CYCLONEDDS_URI={uri}: {path} is not a file")
        try:
            ET.parse(path)
        except (ET.ParseError, OSError) as err:
            raise InputError(f"CYCLONEDDS_URI={uri}: {path} is not valid XML: {err}") from None
