"""Ctrl-C (SIGINT to the process group) of a 2-worker PointMaze collect after ARGV[1] seconds: the workers' signal masks
as they start, the exit code, the last lines of output and any staging folder left.

    python bench/checks/ctrl_c_collect_probe.py 2.5
"""

import glob
import os
import signal
import subprocess
import sys
import time

env = {**os.environ, "MINARI_DATASETS_PATH": "/tmp/probe3"}
p = subprocess.Popen(
    [
        sys.executable,
        "-m",
        "sb3_helios.cli",
        "collect",
        "--env",
        "PointMaze_Large-v3",
        "--out",
        "probe/m-v0",
        "--episodes",
        "3000",
        "--workers",
        "2",
        "--no-progress",
    ],
    env=env,
    stdout=subprocess.PIPE,
    stderr=subprocess.STDOUT,
    text=True,
    start_new_session=True,
    preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
)
t0 = time.time()
seen = set()
while time.time() - t0 < float(sys.argv[1]):
    for c in subprocess.run(["pgrep", "-P", str(p.pid)], capture_output=True, text=True).stdout.split():
        try:
            st = {
                line.split(":")[0]: line.split(":")[1].strip()
                for line in open(f"/proc/{c}/status")
                if line.startswith(("SigBlk", "SigIgn"))
            }
        except OSError:
            continue
        key = (c, st.get("SigBlk"), st.get("SigIgn"))
        if key not in seen:
            seen.add(key)
            print(f"{time.time() - t0:5.2f}s child {c} SigBlk {st.get('SigBlk')} SigIgn {st.get('SigIgn')}")
    time.sleep(0.05)
os.killpg(p.pid, signal.SIGINT)
out, _ = p.communicate(timeout=60)
print("rc", p.returncode, "output:", out.strip().splitlines()[-5:], "staging left:", glob.glob("/tmp/probe3/probe/.m-v0*"))
