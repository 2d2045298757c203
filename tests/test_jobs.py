"""The job layer (dft_data.jobs): rerun rule, resume, temp cleanup, whole-job counts, cancel on the first
error, the same bytes on 1 / 2 workers and Dask, workers that die with their parent; no library module
imports rich."""

from __future__ import annotations

import importlib.util
import json
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import pytest

from dft_data.atomic import write_text
from dft_data.errors import DftInputError
from dft_data.jobs import Job, Record, Unit, pool_size, run_job
from dft_data.jobs.local import MAX_THREAD_WORKERS, QUEUED_PER_WORKER, local_workers
from dft_data.jobs.manifest import TMP_PATTERN

REPO = Path(__file__).resolve().parents[1]


def square_unit(payload: dict[str, Any]) -> Record:
    """Write value**2 to the payload's path (and an ``.ran`` marker beside it); fail where asked."""
    path = Path(payload["path"])
    if payload.get("fail"):
        raise DftInputError(path.with_suffix(".in"), f"bad unit {payload['value']}", line=3)
    time.sleep(payload.get("sleep", 0.0))
    if payload.get("pids"):  # which process and thread ran it (outside OUT)
        write_text(Path(payload["pids"]) / f"{os.getpid()}-{threading.get_native_id()}", "")
    write_text(path.with_suffix(".ran"), "")
    write_text(path, f"{payload['value'] ** 2}\n")
    return {"value": payload["value"], "square": payload["value"] ** 2}


def _sum(records: Mapping[str, Record]) -> dict[str, Any]:
    return {"counts": {"units": len(records), "squares": sum(r["square"] for r in records.values())}}


def _job(out: Path, values: range | list[int], options: dict | None = None, fail: int | None = None,
         sleep: float = 0.0, pids: Path | None = None, **kw: Any) -> Job:
    units = [Unit(f"u{v:03d}", (f"d/u{v:03d}.txt",),
                  {"path": str(out / "d" / f"u{v:03d}.txt"), "value": v, "fail": v == fail, "sleep": sleep,
                   "pids": None if pids is None else str(pids)}) for v in values]
    return Job(command="square", method="square", options=options or {"power": 2}, inputs={"n": len(units)},
               out=out, units=units, fn=square_unit, summarise=_sum, **kw)


def _files(out: Path) -> dict[str, bytes]:
    return {str(p.relative_to(out)): p.read_bytes() for p in sorted(out.rglob("*")) if p.is_file()}


def _ran(out: Path) -> list[str]:
    return sorted(p.stem for p in (out / "d").glob("*.ran"))


@pytest.fixture
def pool_always(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr("dft_data.jobs.local.MIN_POOL_SECONDS", 0.0)


def test_pool_only_when_the_job_is_big_enough() -> None:
    assert pool_size(1, 1000, 1.0) == 1
    assert pool_size(2, 1, 10.0) == 1
    assert pool_size(2, 299, 0.01) == 1  # 2.99 s of work: start-up would eat the gain
    assert pool_size(2, 300, 0.01) == 2
    assert pool_size(8, 3, 5.0) == 3
    assert pool_size(2, 2, 0.001, threads=True) == 2  # threads cost nothing to start
    assert pool_size(3, 1, 10.0, threads=True) == pool_size(1, 50, 1.0, threads=True) == 1
    assert local_workers(2, 10, 0.01, threads=True) == (2, True)
    assert local_workers(2, 10, 0.01, threads=False) == (1, False)
    many = MAX_THREAD_WORKERS + 1  # past the GIL's share: processes, with their start-up rule
    assert local_workers(many, 10, 0.01, threads=True) == (1, False)
    assert local_workers(many, 1000, 0.01, threads=True) == (many, False)
    with pytest.raises(ValueError):
        pool_size(0, 10, 1.0)


def test_fresh_run_manifest_and_outputs(tmp_path: Path) -> None:
    seen: list[tuple[int, int]] = []
    result = run_job(_job(tmp_path, range(5)), progress=lambda d, t: seen.append((d, t)))
    assert (tmp_path / "d" / "u003.txt").read_text() == "9\n"
    man = json.loads((tmp_path / "manifest.json").read_text())
    assert man == result.manifest and man["complete"] is True
    assert man["counts"] == {"units": 5, "squares": 0 + 1 + 4 + 9 + 16}
    assert {k: man[k] for k in ("version", "command", "method", "options", "inputs")} == {
        "version": 1, "command": "square", "method": "square", "options": {"power": 2}, "inputs": {"n": 5}}
    assert man["units"]["u002"] == {"outputs": ["d/u002.txt"], "record": {"value": 2, "square": 4}}
    assert seen == [(0, 5), (1, 5), (2, 5), (3, 5), (4, 5), (5, 5)]
    assert (result.ran, result.skipped) == (5, 0)


def test_same_options_resume_other_options_refused_overwrite_replaces(tmp_path: Path) -> None:
    run_job(_job(tmp_path, range(6)))
    (tmp_path / "d" / "u004.txt").unlink()
    for p in (tmp_path / "d").glob("*.ran"):
        p.unlink()
    again = run_job(_job(tmp_path, range(6)))
    assert _ran(tmp_path) == ["u004"] and (again.ran, again.skipped) == (1, 5)
    assert again.manifest["counts"]["squares"] == sum(v * v for v in range(6))
    with pytest.raises(DftInputError) as err:
        run_job(_job(tmp_path, range(6), options={"power": 3}))
    assert err.value.path == tmp_path / "manifest.json" and "\n" not in str(err.value)
    want = "written with other options (power 2 -> 3); rerun with --overwrite or another OUT"
    assert want in str(err.value)
    with pytest.raises(DftInputError, match=r"n 6 -> 4"):  # other inputs: refused the same way
        run_job(_job(tmp_path, range(4)))
    assert _ran(tmp_path) == ["u004"]  # nothing ran, nothing was deleted
    stranger = tmp_path / "d" / "notes.txt"  # not written by the job: --overwrite leaves it
    stranger.write_text("mine\n")
    new = run_job(_job(tmp_path, range(3), options={"power": 3}), overwrite=True)
    assert sorted(p.name for p in (tmp_path / "d").glob("*.txt")) == ["notes.txt", "u000.txt", "u001.txt",
                                                                      "u002.txt"]
    assert new.manifest["options"] == {"power": 3} and new.ran == 3 and sorted(new.manifest["units"]) == [
        "u000", "u001", "u002"]


def test_overwrite_deletes_only_listed_files_inside_out(tmp_path: Path) -> None:
    out = tmp_path / "out"
    run_job(_job(out, range(2)))
    victim, outside = tmp_path / "victim.txt", tmp_path / "outside.txt"
    victim.write_text("keep\n")
    outside.write_text("keep\n")
    man = json.loads((out / "manifest.json").read_text())
    man["files"] = ["../victim.txt", str(outside), "d", "manifest.json"]  # a tampered manifest
    (out / "manifest.json").write_text(json.dumps(man))
    run_job(_job(out, range(2), options={"power": 3}), overwrite=True)
    assert victim.read_text() == outside.read_text() == "keep\n" and (out / "d").is_dir()


def pieces_unit(payload: dict[str, Any]) -> Record:
    """Write the payload's part files one by one; fail after ``fail_after`` of them where asked."""
    for i, path in enumerate(payload["paths"]):
        if i == payload["fail_after"]:
            raise DftInputError(Path(path), "interrupted mid-unit")
        write_text(Path(path), f"{payload['value']} {i}\n")
    return {"value": payload["value"], "square": payload["value"] ** 2}


def _pieces_job(out: Path, values: range, options: dict[str, Any], fail: int | None = None) -> Job:
    """Unit v writes d/uVVV_0.txt .. d/uVVV_2.txt; unit ``fail`` stops after its second file."""
    units = []
    for v in values:
        rel = tuple(f"d/u{v:03d}_{i}.txt" for i in range(3))
        payload = {"paths": [str(out / r) for r in rel], "value": v, "fail_after": 2 if v == fail else -1}
        units.append(Unit(f"u{v:03d}", rel, payload))
    return Job(command="pieces", method="pieces", options=options, inputs={"n": len(units)}, out=out,
               units=units, fn=pieces_unit, summarise=_sum)


def test_manifest_lists_every_planned_output_before_the_first_unit(tmp_path: Path) -> None:
    seen: list[dict[str, Any]] = []

    def progress(done: int, total: int) -> None:
        if done == 0:
            seen.append(json.loads((tmp_path / "manifest.json").read_text()))

    run_job(_pieces_job(tmp_path, range(2), {"k": 1}), progress=progress)
    assert seen[0]["units"] == {} and seen[0]["pending"] == [
        "d/u000_0.txt", "d/u000_1.txt", "d/u000_2.txt", "d/u001_0.txt", "d/u001_1.txt", "d/u001_2.txt"]
    assert json.loads((tmp_path / "manifest.json").read_text())["pending"] == []


def test_overwrite_removes_the_outputs_of_a_unit_interrupted_mid_way(tmp_path: Path) -> None:
    with pytest.raises(DftInputError, match="interrupted mid-unit"):
        run_job(_pieces_job(tmp_path / "out", range(4), {"k": 1}, fail=2))
    old = json.loads((tmp_path / "out" / "manifest.json").read_text())
    assert sorted(old["units"]) == ["u000", "u001"]
    assert (tmp_path / "out" / "d" / "u002_1.txt").is_file()  # half-written with the old options
    assert "d/u003_0.txt" in old["pending"]  # planned, never started
    run_job(_pieces_job(tmp_path / "out", range(1, 2), {"k": 2}), overwrite=True)
    run_job(_pieces_job(tmp_path / "fresh", range(1, 2), {"k": 2}))
    assert _files(tmp_path / "out") == _files(tmp_path / "fresh")


def test_another_commands_out_is_refused_even_with_overwrite(tmp_path: Path) -> None:
    run_job(_job(tmp_path, range(2)))
    other = _job(tmp_path, range(2))
    other = Job(**{**other.__dict__, "command": "cube"})
    with pytest.raises(DftInputError, match="output of `dft square`"):
        run_job(other, overwrite=True)
    assert (tmp_path / "d" / "u001.txt").is_file()


def test_stale_temporary_files_removed_on_resume(tmp_path: Path) -> None:
    run_job(_job(tmp_path, range(3)))
    stale = [tmp_path / "d" / ".u001.txt.ugo02l12.tmp", tmp_path / ".manifest.json.a_b3c4d5.tmp"]
    kept = [tmp_path / "d" / "my.tmp", tmp_path / "d" / ".u001.txt.short.tmp"]
    for p in stale + kept:
        p.write_bytes(b"x" * 1000)
    assert all(TMP_PATTERN.match(p.name) for p in stale) and not any(TMP_PATTERN.match(p.name) for p in kept)
    run_job(_job(tmp_path, range(3)))
    assert not any(p.exists() for p in stale) and all(p.exists() for p in kept)


def test_interrupted_then_resumed_counts_the_whole_job(tmp_path: Path) -> None:
    whole = run_job(_job(tmp_path / "one", range(8))).manifest
    with pytest.raises(DftInputError, match="bad unit 5") as err:
        run_job(_job(tmp_path / "two", range(8), fail=5))
    assert err.value.line == 3
    partial = json.loads((tmp_path / "two" / "manifest.json").read_text())
    assert partial["complete"] is False and sorted(partial["units"]) == [f"u{v:03d}" for v in range(5)]
    resumed = run_job(_job(tmp_path / "two", range(8)))
    assert (resumed.ran, resumed.skipped) == (3, 5)
    assert resumed.manifest == whole
    assert _files(tmp_path / "two") == _files(tmp_path / "one")


def test_lost_record_is_recounted_or_redone(tmp_path: Path) -> None:
    run_job(_job(tmp_path, range(4)))
    man = json.loads((tmp_path / "manifest.json").read_text())
    del man["units"]["u002"]  # a run killed after the unit wrote its file, before the record was saved
    (tmp_path / "manifest.json").write_text(json.dumps(man))
    for p in (tmp_path / "d").glob("*.ran"):
        p.unlink()
    redone = run_job(_job(tmp_path, range(4)))
    assert _ran(tmp_path) == ["u002"] and redone.manifest["counts"]["squares"] == 14
    (tmp_path / "manifest.json").write_text(json.dumps(man))
    (tmp_path / "d" / "u002.ran").unlink()

    def recount(unit: Unit) -> Record:
        v = int((tmp_path / unit.outputs[0]).read_text())
        return {"value": unit.payload["value"], "square": v}

    again = run_job(_job(tmp_path, range(4), recount=recount))
    assert _ran(tmp_path) == [] and again.manifest == redone.manifest


def test_first_error_cancels_the_rest_serial(tmp_path: Path) -> None:
    with pytest.raises(DftInputError, match="bad unit 2"):
        run_job(_job(tmp_path, range(10), fail=2))
    assert _ran(tmp_path) == ["u000", "u001"]


def test_first_error_cancels_the_rest_on_a_pool(tmp_path: Path, pool_always: None) -> None:
    # the first units go to the two spawned workers' queue, the next is the first this process runs itself
    ahead = 2 * QUEUED_PER_WORKER
    with pytest.raises(DftInputError, match=f"bad unit {ahead}"):
        run_job(_job(tmp_path / "here", range(60), fail=ahead, sleep=0.05), workers=3)
    assert set(_ran(tmp_path / "here")) <= {f"u{v:03d}" for v in range(ahead)}  # nothing after the error ran
    partial = json.loads((tmp_path / "here" / "manifest.json").read_text())
    assert sorted(partial["units"]) == _ran(tmp_path / "here")  # what did finish is recorded
    # an error in a spawned worker comes back intact through pickling and stops the job (this process
    # would need 12 s of worker start-up to run all 60 units by itself)
    with pytest.raises(DftInputError, match="bad unit 1") as err:
        run_job(_job(tmp_path / "there", range(60), fail=1, sleep=0.2), workers=3)
    assert err.value.path == tmp_path / "there" / "d" / "u001.in" and err.value.line == 3
    assert len(_ran(tmp_path / "there")) < 59
    partial = json.loads((tmp_path / "there" / "manifest.json").read_text())
    assert sorted(partial["units"]) == _ran(tmp_path / "there")


@pytest.mark.parametrize("where", ["here", "thread"])
def test_first_error_cancels_the_rest_on_threads(tmp_path: Path, where: str) -> None:
    # this thread runs unit 2 * QUEUED_PER_WORKER first; unit 1 fails in the worker thread
    fail = 2 * QUEUED_PER_WORKER if where == "here" else 1
    with pytest.raises(DftInputError, match=f"bad unit {fail}") as err:
        run_job(_job(tmp_path, range(60), fail=fail, sleep=0.05, threads=True), workers=3)
    assert err.value.line == 3
    ran = _ran(tmp_path)
    assert len(ran) <= 2 * QUEUED_PER_WORKER + 2  # the queued units were cancelled
    partial = json.loads((tmp_path / "manifest.json").read_text())
    assert partial["complete"] is False and sorted(partial["units"]) == ran


def test_same_bytes_on_threads(tmp_path: Path) -> None:
    serial = run_job(_job(tmp_path / "w1", range(30), threads=True)).manifest
    for workers in (2, 3):
        out = tmp_path / f"w{workers}"
        result = run_job(_job(out, range(30), sleep=0.01, pids=tmp_path / f"pids{workers}", threads=True),
                         workers=workers)
        names = [p.name for p in (tmp_path / f"pids{workers}").iterdir()]
        assert {n.split("-")[0] for n in names} == {str(os.getpid())} and len(names) == workers
        assert _files(out) == _files(tmp_path / "w1") and result.manifest == serial


def test_same_bytes_on_one_two_workers_and_dask(tmp_path: Path, pool_always: None) -> None:
    run_job(_job(tmp_path / "w1", range(12)))
    run_job(_job(tmp_path / "w2", range(12)), workers=2)
    one = _files(tmp_path / "w1")
    assert len(one) == 25 and _files(tmp_path / "w2") == one
    run_job(_job(tmp_path / "s40", range(40)))
    run_job(_job(tmp_path / "w3", range(40), sleep=0.1, pids=tmp_path / "pids"), workers=3)
    assert len(list((tmp_path / "pids").iterdir())) >= 2  # spawned workers did run units
    assert _files(tmp_path / "w3") == _files(tmp_path / "s40")
    from dask.distributed import LocalCluster

    with LocalCluster(n_workers=1, threads_per_worker=2, processes=False, dashboard_address=None) as cluster:
        run_job(_job(tmp_path / "dask", range(12)), scheduler=cluster.scheduler_address)
        with pytest.raises(DftInputError, match="bad unit 3") as err:  # errors come back intact from Dask too
            run_job(_job(tmp_path / "dask_bad", range(12), fail=3), scheduler=cluster.scheduler_address)
        assert err.value.line == 3
    assert _files(tmp_path / "dask") == one


_ORPHAN_SCRIPT = textwrap.dedent('''
    import os, sys, time
    from pathlib import Path
    import dft_data.jobs.local as local
    from dft_data.atomic import write_text
    from dft_data.jobs import Job, Unit, run_job

    def unit(payload):
        write_text(Path(payload["out"]) / "pids" / str(os.getpid()), "")
        time.sleep(0.2)
        write_text(Path(payload["out"]) / f"u{payload['i']:03d}.txt", "done")
        return {}

    if __name__ == "__main__":
        out = Path(sys.argv[1])
        local.MIN_POOL_SECONDS = 0.0
        units = [Unit(f"u{i:03d}", (f"u{i:03d}.txt",), {"out": str(out), "i": i}) for i in range(200)]
        job = Job(command="orphan", method="-", options={}, inputs={}, out=out, units=units, fn=unit,
                  summarise=lambda r: {"counts": {"units": len(r)}})
        run_job(job, workers=3)  # this process and two spawned workers
''')


_MAIN_SCRIPT = textwrap.dedent('''
    import os, sys
    from pathlib import Path
    out = Path(sys.argv[1])
    out.mkdir(exist_ok=True)
    (out / f"main_run_by_{os.getpid()}").write_text("")  # outside the guard: a re-import would run it
    if __name__ == "__main__":
        import dft_data.jobs.local as local
        from dft_data.jobs import Job, Unit, run_job
        from where_unit import where
        local.MIN_POOL_SECONDS = 0.0
        units = [Unit(f"u{i:03d}", (f"u{i:03d}.txt",), {"out": str(out), "i": i}) for i in range(24)]
        job = Job(command="where", method="-", options={}, inputs={}, out=out, units=units, fn=where,
                  summarise=lambda r: {"counts": {"units": len(r)}})
        run_job(job, workers=2)
''')
_WHERE_UNIT = textwrap.dedent('''
    import os, sys, time
    from pathlib import Path
    from dft_data.atomic import write_text

    def where(payload):
        time.sleep(0.05)
        write_text(Path(payload["out"]) / f"u{payload['i']:03d}.txt", "done")
        main = getattr(sys.modules["__main__"], "__file__", None)
        return {"pid": os.getpid(), "main": main, "typer": "typer" in sys.modules}
''')


def test_spawned_workers_do_not_import_the_parents_main(tmp_path: Path) -> None:
    """With the unit function in a module of its own, a spawned worker imports that module only: not the
    parent's script (for ``dft``, the CLI with typer and rich)."""
    (tmp_path / "main.py").write_text("import typer\n" + _MAIN_SCRIPT)
    (tmp_path / "where_unit.py").write_text(_WHERE_UNIT)
    out = tmp_path / "out"
    parent = subprocess.run([sys.executable, str(tmp_path / "main.py"), str(out)], cwd=REPO, timeout=300,
                            capture_output=True, text=True)
    assert parent.returncode == 0, parent.stderr
    records = [u["record"] for u in json.loads((out / "manifest.json").read_text())["units"].values()]
    mains = {int(p.name.rsplit("_", 1)[1]) for p in out.glob("main_run_by_*")}
    workers = {r["pid"] for r in records} - mains
    assert len(mains) == 1 and len(workers) == 1  # the script ran once, in the parent; a worker ran units
    assert {(r["main"], r["typer"]) for r in records if r["pid"] in workers} == {(None, False)}
    assert {r["main"] for r in records if r["pid"] in mains} == {str(tmp_path / "main.py")}


def _alive(pid: int) -> bool:
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except FileNotFoundError:
        return False
    return "\nState:\tZ" not in status


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_workers_end_when_the_parent_is_killed(tmp_path: Path) -> None:
    script = tmp_path / "orphan.py"
    script.write_text(_ORPHAN_SCRIPT)
    out = tmp_path / "out"
    parent = subprocess.Popen([sys.executable, str(script), str(out)], cwd=REPO)
    try:
        deadline = time.monotonic() + 120
        workers: list[int] = []
        while time.monotonic() < deadline and (len(workers) < 2 or not list(out.glob("u*"))):
            assert parent.poll() is None, "the run ended before it could be killed"
            time.sleep(0.1)
            workers = [int(p.name) for p in out.glob("pids/*") if int(p.name) != parent.pid]
        assert len(workers) == 2
    finally:
        parent.send_signal(signal.SIGKILL)
        parent.wait()
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and any(_alive(pid) for pid in workers):
        time.sleep(0.1)
    assert not any(_alive(pid) for pid in workers)
    written = len(list(out.glob("u*.txt")))
    time.sleep(1.0)
    assert len(list(out.glob("u*.txt"))) == written < 200


def test_pipelines_do_not_import_rich() -> None:
    code = ("import sys, dft_data.flow.pipeline, dft_data.hardset.pipeline, dft_data.jobs; "
            "print(sorted(m for m in sys.modules if m == 'rich' or m.startswith('rich.')))")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=REPO)
    assert res.stdout.strip() == "[]"


ALL_MODULES = textwrap.dedent("""
    import importlib, importlib.util, pkgutil, sys
    import dft_bench, dft_data
    has_torch = importlib.util.find_spec("torch") is not None
    skipped = []
    for pkg in (dft_data, dft_bench):
        for info in pkgutil.walk_packages(pkg.__path__, pkg.__name__ + "."):
            try:
                importlib.import_module(info.name)
            except ModuleNotFoundError as e:
                if has_torch or (e.name or "").split(".")[0] != "torch":
                    raise
                skipped.append(info.name)
    print(len(skipped), sorted(m for m in sys.modules if m.split(".")[0] == "rich"))
""")


def test_no_library_module_imports_rich() -> None:
    """Every module of dft_data and dft_bench (those needing torch only where it is installed) imports
    without rich: progress goes through callbacks and the terminal tables live in cli/."""
    res = subprocess.run([sys.executable, "-c", ALL_MODULES], capture_output=True, text=True, check=True,
                         cwd=REPO)
    skipped, loaded = res.stdout.strip().split(" ", 1)
    assert loaded == "[]"
    if importlib.util.find_spec("torch") is not None:
        assert skipped == "0"
