"""Issue 17, batches: damaged resume records, odd file names, the output folder inside an
input folder, earlier runs' rows, symlinked duplicates, workers outliving their parent,
and checks made before the first fit."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import trimesh

import shrs
from shrs import batch
from shrs.cli import main

LMAX, NU = 4, 1e-3


def _cells(folder: Path, count: int = 3) -> list:
    folder.mkdir(parents=True, exist_ok=True)
    vertices, faces = shrs.icosphere(2)
    paths = []
    for i in range(count):
        path = folder / f"cell{i}.ply"
        trimesh.Trimesh(vertices * [1.0 + 0.1 * i, 1.0, 0.9], faces, process=False).export(path)
        paths.append(path)
    return paths


def _record(out: Path, stem: str, kind: str) -> Path:
    return next(p for p in (out / kind).iterdir() if p.name.startswith(stem))


def _flip_a_byte_inside(path: Path, member: str = "coefficients.npy") -> None:
    """Flip one byte inside a member's stored data: the same size, a bad CRC."""
    import struct
    import zipfile

    with zipfile.ZipFile(path) as archive:
        info = archive.getinfo(member)
    data = bytearray(path.read_bytes())
    name_length, extra_length = struct.unpack("<HH", data[info.header_offset + 26:info.header_offset + 30])
    start = info.header_offset + 30 + name_length + extra_length
    data[start + info.compress_size // 2] ^= 0xFF
    path.write_bytes(bytes(data))


@pytest.mark.parametrize("damage, why", [
    ("null", "holds a JSON null, not a record"),
    ("[1, 2]", "holds a JSON list, not a record"),
    ('{"key": 3}', "lacks its key, row or sizes"),
    ("\x00\x01garbage", "is not valid JSON"),
    ("bad crc", "is truncated or corrupt"),
])
@pytest.mark.parametrize("fmt", ["csv", "parquet"])
def test_a_damaged_resume_record_means_fit_it_again(tmp_path, damage, why, fmt):
    # A sidecar holding JSON null or a list, or a fit file of the recorded size with a bad
    # CRC, aborted the whole batch (exit 70, no tables), again on every rerun.
    if fmt == "parquet":
        pytest.importorskip("pyarrow")
    _cells(tmp_path / "in")
    out = tmp_path / "out"
    assert batch.run_batch([tmp_path / "in"], out, LMAX, NU, progress=False, table=fmt).fitted == 3
    if damage == "bad crc":
        _flip_a_byte_inside(_record(out, "cell1", "fits"))
    else:
        _record(out, "cell1", ".shrs-batch").write_text(damage)
    again = batch.run_batch([tmp_path / "in"], out, LMAX, NU, progress=False, table=fmt)
    assert (again.fitted, again.resumed, again.failed) == (1, 2, 0)
    results = batch.read_table(out / f"results.{fmt}")
    assert list(results["status"]) == ["ok"] * 3
    assert results["warnings"][1].startswith("resume record damaged (") and why in results["warnings"][1]
    assert "fitted again" in results["warnings"][1] and results["warnings"][0] == ""
    # the refit is the fit, and the record is whole again
    again = shrs.SHFit.load(out / results["fit_file"][1])
    np.testing.assert_array_equal(again.coefficients, shrs.fit(tmp_path / "in" / "cell1.ply", LMAX, NU).coefficients)
    third = batch.run_batch([tmp_path / "in"], out, LMAX, NU, progress=False, table=fmt)
    assert (third.fitted, third.resumed) == (0, 3)


def test_a_file_name_that_is_not_utf8_does_not_stop_the_batch(tmp_path, capsys):
    # One such name aborted the whole batch (UnicodeEncodeError in _output_name).
    folder = tmp_path / "in"
    _cells(folder, 2)
    odd = os.fsencode(folder) + b"/caf\xe9.ply"
    with open(odd, "wb") as handle:
        handle.write((folder / "cell0.ply").read_bytes())
    name = os.fsdecode(odd)
    out = tmp_path / "out"
    assert main(["batch", str(folder), "--out", str(out), "--lmax", "4", "--nu", "1e-3", "--table", "csv"]) in (0, 8)
    printed = capsys.readouterr().out
    assert "caf\\xe9.ply" in printed  # shown escaped, never a UnicodeEncodeError
    results = batch.read_table(out / "results.csv")
    # CSV keeps the name's own bytes (surrogateescape), so the path column round-trips
    assert name in list(results["path"])
    row = list(results["path"]).index(name)
    assert results["name"][row].startswith("caf_.ply-")
    assert Path(results["path"][row]).is_file()
    others = [i for i in range(3) if i != row]
    assert [results["status"][i] for i in others] == ["ok", "ok"]
    if results["status"][row] == "ok":  # once the loader reads such names (trimesh does not yet)
        assert (out / results["fit_file"][row]).is_file()
    # the same name in Parquet, whose text must be UTF-8: its byte as \xNN
    pytest.importorskip("pyarrow")
    batch.run_batch([folder], out, LMAX, NU, progress=False, table="parquet")
    paths = list(batch.read_table(out / "results.parquet")["path"])
    assert name.encode("utf-8", "surrogateescape").decode("utf-8", "backslashreplace") in paths


def test_the_output_folder_is_never_an_input(tmp_path):
    # With --out inside the input folder each rerun fitted the batch's own outputs: 2 -> 4 -> 6 rows.
    folder = tmp_path / "in"
    _cells(folder, 2)
    out = folder / "results"
    for _ in range(3):
        summary = batch.run_batch([folder], out, LMAX, NU, remesh="icosphere:2", progress=False, table="csv")
        assert summary.total == 2 and summary.earlier == 0
    assert len(batch.read_table(out / "results.csv")["path"]) == 2
    # named by a pattern, or the folder itself, it is skipped just the same
    assert list(batch.expand_inputs([str(folder / "**" / "*.ply"), out], exclude=out)) == [
        folder / "cell0.ply", folder / "cell1.ply"]


def test_a_batch_into_a_used_folder_keeps_the_earlier_rows(tmp_path):
    # A second batch into the same --out rewrote the tables with its own inputs only.
    first, second = _cells(tmp_path / "a", 2), _cells(tmp_path / "b", 1)
    out = tmp_path / "out"
    batch.run_batch([tmp_path / "a"], out, LMAX, NU, progress=False, table="csv")
    summary = batch.run_batch([tmp_path / "b"], out, LMAX, NU, progress=False, table="csv")
    assert (summary.total, summary.fitted, summary.earlier) == (1, 1, 2)
    results = batch.read_table(out / "results.csv")
    assert [Path(p) for p in results["path"]] == [second[0], *first]  # this run's rows, then the earlier ones
    coefficients = batch.read_table(out / "coefficients.csv")
    assert [Path(p) for p in coefficients["path"]] == [second[0], *first]
    for i, path in enumerate([second[0], *first]):
        expected = shrs.fit(path, LMAX, NU).coefficients
        row = np.array([coefficients[c][i] for c in batch.aics_columns(LMAX)])
        np.testing.assert_allclose(batch.from_aics_row(row, LMAX), expected, rtol=1e-12, atol=1e-15)
    # an earlier row at another lmax stays in the results, not in this lmax's coefficient columns
    summary = batch.run_batch([tmp_path / "b"], out, LMAX + 1, NU, progress=False, table="csv")
    assert summary.earlier == 2
    assert list(batch.read_table(out / "results.csv")["lmax"]) == [LMAX + 1, LMAX, LMAX]
    assert [Path(p) for p in batch.read_table(out / "coefficients.csv")["path"]] == [second[0]]
    # rows whose outputs were deleted are not resurrected
    for fit_file in (out / "fits").glob("cell1*"):
        fit_file.unlink()
    batch.run_batch([tmp_path / "b"], out, LMAX + 1, NU, progress=False, table="csv")
    assert len(batch.read_table(out / "results.csv")["path"]) == 2


def test_symlinked_duplicates_are_fitted_once(tmp_path):
    folder = tmp_path / "in"
    paths = _cells(folder, 2)
    (folder / "again.ply").symlink_to(paths[1])
    (tmp_path / "linked").symlink_to(folder, target_is_directory=True)
    found = list(batch.expand_inputs([folder, tmp_path / "linked", paths[0]]))
    assert [p.name for p in found] == ["again.ply", "cell0.ply"]
    summary = batch.run_batch([folder, tmp_path / "linked"], tmp_path / "out", LMAX, NU, progress=False, table="csv")
    assert summary.total == 2


LONG_BATCH = r"""
import sys
from pathlib import Path
import trimesh, shrs
from shrs import batch
folder = Path(sys.argv[1])
vertices, faces = shrs.uv_sphere(150, 150)
for i in range(4):
    trimesh.Trimesh(vertices * [1 + 0.01 * i, 1, 0.9], faces, process=False).export(folder / f"big{i}.ply")
print("READY", flush=True)
batch.run_batch([folder], folder / "out", 60, 1e-6, workers=2, solver="normal-equations", progress=False)
"""


def _children(pid: int) -> set:
    found = set()
    for task in Path(f"/proc/{pid}/task").iterdir():
        text = (task / "children").read_text().split()
        found.update(int(c) for c in text)
    for child in list(found):
        try:
            found |= _children(child)
        except OSError:
            pass
    return found


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


@pytest.mark.skipif(not Path("/proc/self/task").exists(), reason="needs /proc to find the workers")
def test_workers_exit_when_the_batch_parent_is_killed(tmp_path):
    # kill -9 of a `batch --workers N` parent left its workers (and the resource tracker)
    # running for good, about 130 MB each.
    process = subprocess.Popen([sys.executable, "-c", LONG_BATCH, str(tmp_path)], stdout=subprocess.PIPE, text=True)
    try:
        assert process.stdout.readline().strip() == "READY"
        deadline = time.monotonic() + 120
        workers: set = set()
        while time.monotonic() < deadline and len(workers) < 3:  # two workers and the resource tracker
            time.sleep(0.5)
            workers = _children(process.pid)
        assert len(workers) >= 3, workers
        time.sleep(2.0)  # the workers are inside their fits now
        process.send_signal(signal.SIGKILL)
        process.wait(timeout=30)
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and any(_alive(w) for w in workers):
            time.sleep(0.2)
        survivors = [w for w in workers if _alive(w)]
        for pid in survivors:
            os.kill(pid, signal.SIGKILL)
        assert not survivors, f"processes outlived the batch: {survivors}"
        # a worker stopped inside a fit removed its temporary files (the killed parent's
        # table temporaries stay: SIGKILL leaves no chance to remove them)
        assert not [p for p in (tmp_path / "out" / "fits").iterdir() if ".tmp" in p.name]
    finally:
        if process.poll() is None:
            process.kill()


@pytest.mark.parametrize("flags, needle", [
    (["--remesh", "uv:0x0"], "n_lat must be >= 1"),
    (["--solver", "kernel-form"], '"kernel-form" needs nu > 0'),
    (["--centre", "1e400,0,0"], "centre must be a finite (3,) point"),
    (["--nu", "1.7e308"], "is too large"),
])
def test_batch_checks_what_needs_no_mesh_before_the_first_fit(tmp_path, capsys, monkeypatch, flags, needle):
    # These failed once per mesh, after each fit.
    _cells(tmp_path / "in", 2)

    def never(*args, **kwargs):
        raise AssertionError("a mesh was fitted before the options were checked")

    monkeypatch.setattr(shrs._batch_stream, "fit", never)
    argv = ["batch", str(tmp_path / "in"), "--out", str(tmp_path / "out"), "--lmax", "4", *flags]
    if "--nu" not in flags:
        argv += ["--nu", "0"]
    code = main(argv)
    err = capsys.readouterr().err
    assert needle in err and err.startswith("shrs: error:") and err.count("\n") == 1, err
    assert code == 4
    with pytest.raises(shrs.ParameterError):
        batch.run_batch([tmp_path / "in"], tmp_path / "out2", 4, 0.0, remesh={"sphere": "uv", "n_lat": 0})
    assert not (tmp_path / "out2").exists()


def test_bad_inputs_and_dask_addresses_are_typed_errors_not_internal_ones(capsys, tmp_path):
    # fit_many([42]) and --dask bogus://x said "internal error".
    result = next(shrs.fit_many([42], 2, 1e-3, progress=False))
    assert (result.status, result.error_type) == ("failed", "MeshError")
    assert "expected a trimesh.Trimesh, a mesh file path or an (n, 3) array of points, got int 42" in result.error
    pytest.importorskip("distributed")
    _cells(tmp_path / "in", 1)
    code = main(["batch", str(tmp_path / "in"), "--out", str(tmp_path / "out"), "--lmax", "2", "--dask", "bogus://x"])
    err = capsys.readouterr().err
    assert code == 4 and "--dask 'bogus://x': cannot connect to a Dask scheduler there" in err
    assert "internal error" not in err


def test_a_remesh_that_no_longer_matches_its_crc_is_made_again(tmp_path):
    # Outputs of an in-process batch are not fsynced one by one, so after a power cut one can
    # hold zeros at its recorded size: the sidecar's CRC-32 tells the rerun to redo it.
    _cells(tmp_path / "in")
    out = tmp_path / "out"
    first = batch.run_batch([tmp_path / "in"], out, LMAX, NU, remesh=1, progress=False, table="csv")
    assert first.fitted == 3
    remesh = _record(out, "cell1", "meshes")
    good = remesh.read_bytes()
    remesh.write_bytes(good[:-64] + bytes(64))
    again = batch.run_batch([tmp_path / "in"], out, LMAX, NU, remesh=1, progress=False, table="csv")
    assert (again.fitted, again.resumed) == (1, 2)
    warnings = batch.read_table(out / "results.csv")["warnings"]
    assert "does not match its recorded CRC-32" in warnings[1] and "fitted again" in warnings[1]
    assert remesh.read_bytes() == good


def test_an_in_process_batch_fsyncs_per_barrier_not_per_file(tmp_path, monkeypatch):
    import os as os_module

    _cells(tmp_path / "in")
    calls = []
    real = os_module.fsync
    monkeypatch.setattr(os_module, "fsync", lambda fd: (calls.append(fd), real(fd))[1])
    barriers = []
    real_sync = shrs._io.SyncBarrier.sync
    monkeypatch.setattr(shrs._io.SyncBarrier, "sync", lambda self: (barriers.append(len(self.pending)),
                                                                    real_sync(self))[1])
    summary = batch.run_batch([tmp_path / "in"], tmp_path / "out", LMAX, NU, remesh=1, progress=False, table="csv")
    assert summary.fitted == 3
    # 3 inputs x (fit, remesh, sidecar) made durable by the final barrier, before the tables
    assert barriers[-1] == 9 and sum(barriers) == 9
    if shrs._io._syncfs_function() is not None:
        assert len(calls) == 4  # the two tables: each file and its folder


def test_an_in_process_batch_killed_midway_resumes_to_the_same_outputs(tmp_path):
    # The in-process batch no longer fsyncs each file; a SIGKILL must still leave every
    # output either absent or whole (atomic renames), and the rerun redo exactly the rest.
    paths = _cells(tmp_path / "in", 40)
    out = tmp_path / "out"
    argv = [sys.executable, "-m", "shrs.cli", "batch", str(tmp_path / "in"), "--out", str(out), "--lmax", "4",
            "--nu", repr(NU), "--remesh", "icosphere:2", "--table", "csv"]
    process = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        for _ in range(4):  # progress lines: kill after a few inputs are done
            assert process.stdout.readline().startswith("[")
        process.kill()
        process.wait(timeout=30)
    finally:
        if process.poll() is None:
            process.kill()
    done_before = len(list((out / ".shrs-batch").glob("*.json")))
    assert done_before >= 4  # usually well short of 40; a fast machine may finish first
    again = batch.run_batch([tmp_path / "in"], out, 4, NU, remesh="icosphere:2", progress=False, table="csv")
    assert (again.fitted + again.resumed, again.failed) == (40, 0)
    assert again.resumed >= done_before - 1  # the last sidecar may have missed its rename
    reference = batch.run_batch([tmp_path / "in"], tmp_path / "ref", 4, NU, remesh="icosphere:2", progress=False,
                                table="csv")
    assert reference.fitted == 40
    for kind in ("fits", "meshes"):
        names = sorted(p.name for p in (out / kind).iterdir() if not p.name.startswith("."))
        assert names == sorted(p.name for p in (tmp_path / "ref" / kind).iterdir())
    for p in paths:
        name = shrs._batch_files._output_name(p)
        ours = shrs.SHFit.load(out / "fits" / f"{name}.npz")
        np.testing.assert_array_equal(ours.coefficients, shrs.SHFit.load(tmp_path / "ref" / "fits" / f"{name}.npz").coefficients)
        mesh = f"meshes/{name}.ply"
        assert (out / mesh).read_bytes() == (tmp_path / "ref" / mesh).read_bytes()
    results = batch.read_table(out / "results.csv")
    assert list(results["status"]) == ["ok"] * 40
