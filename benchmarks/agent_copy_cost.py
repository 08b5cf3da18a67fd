"""CPU per delivered copy in an agent process, without Zenoh (issue 11, deliverable 3).

What ``agentcomm/roles/node.py`` does with every sealed DATA copy it receives: check its tag
(``RoleKeys.open``), parse its header, decode it; and what a sender does per copy (seal).
Printed in microseconds per copy, best of three; ``decode_data`` is shown both with the
header handed in (what the node does) and parsing it again (what it did before).  In-process
timings are far less noisy than a networked run's CPU per step on a shared machine.

    python benchmarks/agent_copy_cost.py

Not a test: figures depend on the machine.
"""

from __future__ import annotations

import timeit

import numpy as np

from agentcomm.protocol import auth
from agentcomm.wire import Header, data_f32, decode_data

N = 20_000


def main() -> None:
    master, labels = auth.new_master(), auth.roster(16)
    proxy = auth.derive_role_keys(master, "proxy", labels)
    agent = auth.derive_role_keys(master, "agent-3", labels)
    values = np.arange(64, dtype=np.float32)
    rx, tx = "agentcomm/r1/rx/3", "agentcomm/r1/tx/3"
    msg = proxy.seal(rx, "rx/3", data_f32(5, 3, 7, 9, 0, 1, values))
    plain = data_f32(3, 5, 7, 9, 0, 1, values)
    header = Header.unpack(msg)
    cases = {
        "open (tag check)": lambda: agent.open(rx, "rx/3", msg),
        "Header.unpack": lambda: Header.unpack(msg),
        "decode_data, header parsed again": lambda: decode_data(msg),
        "decode_data, header handed in": lambda: decode_data(msg, header),
        "seal (sender, per copy)": lambda: agent.seal(tx, "tx/3", plain),
    }
    for name, f in cases.items():
        best = min(timeit.repeat(f, number=N, repeat=3)) / N
        print(f"{name:34s} {best * 1e6:6.2f} us")


if __name__ == "__main__":
    main()
