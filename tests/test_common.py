"""Shared helpers (sb3_helios.common): worker processes end with their parent, records, machine records."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
import yaml

PARENT = """
import concurrent.futures as cf, multiprocessing, time
from sb3_helios.common.io import die_with_parent
pool = cf.ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn"), initializer=die_with_parent)
pool.submit(time.sleep, 0).result()  # the worker is up
print(*pool._processes, flush=True)
pool.submit(time.sleep, 300)
time.sleep(0.5)
import os; os._exit(0)  # the parent dies without shutting the pool down (like `kill <pid>`)
"""


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    with open(f"/proc/{pid}/stat") as f:  # a zombie waiting to be reaped is dead too
        return f.read().split(")")[-1].split()[0] != "Z"


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux-only")
def test_spawn_workers_end_when_their_parent_is_killed(tmp_path):
    log = tmp_path / "parent.out"
    with open(log, "w") as f:  # a file, not a pipe: a surviving worker must not keep run() waiting
        subprocess.run([sys.executable, "-c", PARENT], stdout=f, stderr=subprocess.DEVNULL, timeout=600, check=True)
    worker = int(log.read_text().split()[0])
    deadline = time.time() + 120  # generous: CI machines can be slow
    while _alive(worker) and time.time() < deadline:
        time.sleep(0.2)
    assert not _alive(worker), "the worker outlived its parent"


def test_sigterm_raises_terminated_once_then_the_old_handler_is_back() -> None:
    import signal

    from sb3_helios.common.io import Terminated, terminate_as_interrupt

    before = signal.getsignal(signal.SIGTERM)
    saved = False
    with pytest.raises(Terminated):
        with terminate_as_interrupt():
            try:
                os.kill(os.getpid(), signal.SIGTERM)
                time.sleep(5)  # the handler raises here
                pytest.fail("SIGTERM did not raise")
            except KeyboardInterrupt:  # what train() catches to save
                os.kill(os.getpid(), signal.SIGTERM)  # a second one (the parent's forward) is ignored
                time.sleep(0.2)
                saved = True
                raise
    assert saved
    assert signal.getsignal(signal.SIGTERM) is before


def test_a_bare_command_prints_its_help_and_version_prints_the_version(capsys: pytest.CaptureFixture) -> None:
    from sb3_helios import __version__
    from sb3_helios.cli import COMMANDS, main

    assert main([]) == 0
    out = capsys.readouterr().out
    assert out.startswith("usage: helios-sb3") and all(name in out for name in COMMANDS)
    with pytest.raises(SystemExit) as exit_info:
        main(["--version"])
    assert exit_info.value.code == 0 and capsys.readouterr().out.strip() == f"helios-sb3 {__version__}"


def test_records_name_paths_relative_to_their_folder_and_read_old_absolute_ones(tmp_path) -> None:
    """record_path / resolve_recorded: ``./`` or ``../`` paths relative to the record; ids, names and old absolute paths as they are."""
    from pathlib import Path

    from sb3_helios.common.io import record_path, resolve_recorded

    bench, prior = tmp_path / "bench_x", tmp_path / "prior_x" / "skill_model.pt"
    inside = bench / "priors" / "flat_prior" / "flat_prior.pt"
    assert record_path(str(prior), bench) == "../prior_x/skill_model.pt"
    assert record_path(inside, bench) == "./priors/flat_prior/flat_prior.pt" and record_path(str(bench), bench) == "."
    assert record_path({"helios": str(prior)}, bench) == {"helios": "../prior_x/skill_model.pt"}
    kept = ["helios/kitchen-mixed-v0", "kitchen-helios", "logs", None, 3]  # a Minari id, a shipped prior, given as is
    assert [record_path(v, bench) for v in kept] == kept == [resolve_recorded(v, bench) for v in kept]
    for value in (str(prior), str(inside), str(bench), str(tmp_path)):  # round trip; an absolute one is read as is
        assert resolve_recorded(record_path(value, bench), bench) == value == resolve_recorded(value, bench)
    assert resolve_recorded(["../prior_x/skill_model.pt", "helios/a-v0"], bench) == [str(prior), "helios/a-v0"]
    # Moved with what it names, the record names the new place.
    assert resolve_recorded("../prior_x/skill_model.pt", tmp_path / "moved" / "bench_x") == str(
        tmp_path / "moved" / "prior_x" / "skill_model.pt"
    )
    assert Path(resolve_recorded("./a", "relative_folder")).is_absolute()


def test_a_record_moved_without_what_it_names_finds_it_where_it_was(tmp_path) -> None:
    """bench.yml and args.yml record the folder they were written in: a bench moved alone still names its prior."""
    import shutil

    import yaml

    from sb3_helios.benchmark import read_settings, write_settings
    from sb3_helios.training.run_folders import read_run_args, write_run_args

    prior = tmp_path / "runs" / "prior" / "skill_model.pt"
    prior.parent.mkdir(parents=True)
    prior.write_bytes(b"weights")
    bench = tmp_path / "runs" / "bench"
    bench.mkdir()
    write_settings(bench, {"dataset": "helios/kitchen-mixed-v0", "priors": {"helios": str(prior)}})
    write_run_args({"prior": str(prior), "n_timesteps": 10}, bench / "args.yml")
    assert yaml.safe_load((bench / "bench.yml").read_text())["priors"] == {"helios": "../prior/skill_model.pt"}
    moved = tmp_path / "elsewhere" / "deeper" / "bench"
    shutil.move(bench, moved)  # alone: nothing beside it at ../prior
    assert read_settings(moved) == {"dataset": "helios/kitchen-mixed-v0", "priors": {"helios": str(prior)}}
    assert read_run_args(moved / "args.yml") == {"prior": str(prior), "n_timesteps": 10}
    copy = moved.parent / "prior" / "skill_model.pt"  # moved together with its prior: the copy beside it
    copy.parent.mkdir()
    copy.write_bytes(b"weights")
    assert read_settings(moved)["priors"] == {"helios": str(copy)} and read_run_args(moved / "args.yml")["prior"] == str(copy)
    write_settings(moved, read_settings(moved), record_folder=False)  # a published copy names no folder of this machine
    assert "written_in" not in yaml.safe_load((moved / "bench.yml").read_text())


def test_machine_records_append_and_name_each_cpu_kind_once(tmp_path: Path) -> None:
    from sb3_helios.common.machine import MACHINE_NAME, append_machine_record, machine_kinds, read_machine_records

    assert read_machine_records(tmp_path) == []  # none yet
    append_machine_record(tmp_path, epoch=0)
    append_machine_record(tmp_path, epoch=5)
    entries = read_machine_records(tmp_path)
    assert [entry["epoch"] for entry in entries] == [0, 5]
    assert entries[0]["versions"]["torch"] == torch.__version__ and entries[0]["cpu_count"] >= 1
    other = tmp_path / "other"
    other.mkdir()
    (other / MACHINE_NAME).write_text(yaml.safe_dump([{**entries[0], "cpu": "Other CPU", "cpu_capability": "AVX512"}]))
    here = f"{entries[0]['cpu'] or 'unknown CPU'} ({entries[0]['cpu_capability']})"
    assert machine_kinds([tmp_path, other, tmp_path]) == [here, "Other CPU (AVX512)"]
    (other / MACHINE_NAME).write_text("[: not yaml")  # a damaged record is no record, never an error
    assert read_machine_records(other) == [] and machine_kinds([other]) == []
