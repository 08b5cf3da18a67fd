"""What a SIGKILL of a recorder loses, in seconds of recording (wall clock).

    .venv/bin/python benchmarks/recorder_kill_loss.py              # 5 kills
    .venv/bin/python benchmarks/recorder_kill_loss.py --repeat 10 --after 1.5

A child process records NAV episodes with wall-clock log times and a 1 s flush interval; the
parent waits until two chunks are on disk, waits ``--after`` s more, SIGKILLs it, recovers the
file, and prints how far the newest recovered message lies before the kill.  The flush
interval bounds it (about a second); a loaded host adds its scheduling delay.  This was an
assertion in tests/record/test_record_recover.py (< 2.5 s), a flake under load; the test now
checks the structural property (nothing flushed is lost) and the figure lives here.
"""

from __future__ import annotations

import argparse
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from agentcomm.record.reader import Recording, ScanStatus, scan
from agentcomm.record.recover import recover

RECORDER = """
import sys
from agentcomm.methods import make_method
from agentcomm.record.trace import record_in_process
from agentcomm.record.writer import Recorder
from agentcomm.settings import ChannelSettings
from agentcomm.tasks import make_task
rec = Recorder(sys.argv[1])  # wall-clock log times, 1 s flush
print("start", flush=True)
record_in_process(make_task("nav"), make_method("full"), [ChannelSettings(loss=0.5)] * 100000,
                  range(100000), sys.argv[1], batch=1, recorder=rec)
"""


def one_kill(directory: Path, after: float) -> float:
    path = directory / f"killed-{time.monotonic_ns()}.mcap"
    proc = subprocess.Popen([sys.executable, "-c", RECORDER, str(path)],
                            stdout=subprocess.PIPE, text=True)
    try:
        proc.stdout.readline()
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            status = ScanStatus()
            if path.exists() and path.stat().st_size:
                for _ in scan(path, status):
                    pass
            if status.chunks >= 2:
                break
            time.sleep(0.1)
        time.sleep(after)
        os.kill(proc.pid, signal.SIGKILL)
        killed_at = time.time_ns()
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    rec = Recording.load(recover(path, directory / (path.stem + ".fixed.mcap")).output)
    return (killed_at - rec.end_ns) / 1e9


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--after", type=float, default=0.5, help="seconds between 2 chunks and kill")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        lost = [one_kill(Path(d), a.after) for _ in range(a.repeat)]
    print(f"seconds of recording lost by SIGKILL ({a.repeat} kills, flush interval 1 s): "
          f"median {statistics.median(lost):.2f}, max {max(lost):.2f}, "
          f"all {' '.join(f'{x:.2f}' for x in lost)}")


if __name__ == "__main__":
    main()
