"""`python -m vshp_ros.transport.rclpy_adapter.keystore KEYSTORE POLICY ENCLAVE...`: create the
SROS2 keystore if it is missing (governance for $ROS_DOMAIN_ID), every ENCLAVE that is missing,
and every ENCLAVE's signed permissions from POLICY (security.policy_xml). Run as a child of
`vshp run --secure` and of the launch file, because sros2 imports rclpy.
"""

from __future__ import annotations

import sys
from pathlib import Path


def main(argv: list[str]) -> int:
    if len(argv) < 3:
        print("usage: keystore KEYSTORE POLICY ENCLAVE...", file=sys.stderr)
        return 2
    from sros2.keystore import create_enclave, create_keystore, get_enclaves, is_valid_keystore
    from sros2.keystore._permission import create_permission

    keystore, policy, enclaves = Path(argv[0]), Path(argv[1]), argv[2:]
    if not is_valid_keystore(keystore):
        keystore.mkdir(parents=True, exist_ok=True)
        keystore.chmod(0o700)
        create_keystore(keystore)
    have = get_enclaves(keystore)
    for enclave in enclaves:
        if enclave not in have:
            create_enclave(keystore, enclave)
        create_permission(keystore, enclave, policy)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
