"""``frustal active query --export`` and ``label --import`` killed (SIGKILL) in the middle, then the same
command again: the export folder, the ledger and the run folder are what the command leaves without the
kill (no temporary file left behind, no step half there or twice), and an import given again after its
step committed says so and changes nothing."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from label_support import make_label_run

from active.loop import ledger_path
from frustal.cli import main

from .test_executors import ledger_values as ledger_state

pytestmark = pytest.mark.filterwarnings("ignore::UserWarning")

# Runs a frustal command in a child that kills itself (SIGKILL, as kill -9 does) at the KILL_AT-th
# atomic rename (os.replace: every file core.io writes), or just after the ledger commits a step
# (KILL_AT = -1); KILL_AT = 0: no kill, and it prints how many renames the command made.
CHILD = textwrap.dedent(
    """
    import os, signal, sys
    import torch
    torch.set_num_threads(1)
    kill_at, argv = int(sys.argv[1]), sys.argv[2:]
    real_replace, count = os.replace, [0]

    def replace(src, dst, *a, **kw):
        count[0] += 1
        if count[0] == kill_at:
            os.kill(os.getpid(), signal.SIGKILL)
        return real_replace(src, dst, *a, **kw)

    os.replace = replace
    if kill_at == -1:
        from active.ledger import Ledger
        real_commit = Ledger.commit_step

        def commit_then_die(self, *a, **kw):
            real_commit(self, *a, **kw)
            os.kill(os.getpid(), signal.SIGKILL)

        Ledger.commit_step = commit_then_die
    from frustal.cli import main
    rc = main(argv)
    print("RENAMES", count[0], flush=True)
    sys.exit(rc)
    """
)


def child(kill_at: int, argv: list[str]) -> subprocess.CompletedProcess:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    return subprocess.run(
        [sys.executable, "-c", CHILD, str(kill_at), *argv],
        capture_output=True,
        text=True,
        env=env,
        timeout=1800,
    )


def renames(done: subprocess.CompletedProcess) -> int:
    assert done.returncode == 0, done.stderr
    return int(done.stdout.split("RENAMES")[-1].split()[0])


def folder_state(root: Path, leave_out: tuple[str, ...] = ()) -> dict[str, bytes | None]:
    """relative path -> bytes (None for a ledger, compared apart) of every file below `root`."""
    out: dict[str, bytes | None] = {}
    for p in sorted(root.rglob("*")):
        rel = p.relative_to(root).as_posix()
        if p.is_dir() or rel.split("/")[0] in leave_out:
            continue
        out[rel] = None if p.suffix in (".sqlite", ".db") or "-journal" in p.name else p.read_bytes()
    return out


@pytest.fixture(scope="module")
def person_run(tmp_path_factory, kitti_sample) -> Path:
    """A run a person labels, on the real frames (so an export holds images, calibration, velodyne)."""
    return make_label_run(tmp_path_factory.mktemp("kill"), kitti_sample, steps=2)


def copy_run(run: Path, to: Path) -> Path:
    shutil.copytree(run, to, symlinks=True, ignore=shutil.ignore_patterns("locks"))
    return to


def test_an_export_killed_then_run_again_is_the_export_without_the_kill(person_run, tmp_path):
    ref_run = copy_run(person_run, tmp_path / "ref_run")
    n = renames(child(0, ["active", "query", str(ref_run), "--export", str(tmp_path / "ref")]))
    want = folder_state(tmp_path / "ref")
    kinds = {k.split("/")[0] for k in want}
    assert {"answers.csv", "manifest.json", "calib", "image_2", "velodyne", "crops", "maps"} <= kinds
    assert n == len(want)  # every file of the export went through one atomic rename
    for kill_at in sorted({1, n // 2, n}):  # n: the rename of answers.csv, the last
        run, out = copy_run(person_run, tmp_path / f"run{kill_at}"), tmp_path / f"out{kill_at}"
        killed = child(kill_at, ["active", "query", str(run), "--export", str(out)])
        assert killed.returncode == -9, killed.stderr
        assert not (out / "answers.csv").exists()  # an export without it is not complete
        assert any(".tmp-" in p.name for p in out.rglob("*"))  # the killed rename's temporary file
        assert main(["active", "query", str(run), "--export", str(out)]) == 0
        assert folder_state(out) == want, f"killed at rename {kill_at} of {n}"
        led = ledger_path(run, "random", 0)
        assert ledger_state(led) == ledger_state(ledger_path(ref_run, "random", 0))


def edited_answers(export: Path, to: Path) -> Path:
    """The export's label_2 templates as a person's answers: even rows kept as objects (the yaw turned,
    so that they are not the unedited guesses), odd rows Background."""
    to.mkdir()
    for k, f in enumerate(sorted((export / "label_2").glob("*.txt"))):
        parts = f.read_text().split()
        parts[14] = "0.10"
        (to / f.name).write_text((" ".join(parts) if k % 2 == 0 else "Background") + "\n")
    return to


def test_an_import_killed_then_run_again_is_the_import_without_the_kill(person_run, tmp_path, capsys):
    base = copy_run(person_run, tmp_path / "base")
    assert main(["active", "query", str(base), "--export", str(tmp_path / "batch")]) == 0
    answers = edited_answers(tmp_path / "batch", tmp_path / "batch" / "answers_label_2")

    def command(run: Path, out: Path) -> list[str]:
        return ["active", "label", str(run), "--import", str(answers), "--export", str(out)]

    ref_run = copy_run(base, tmp_path / "ref_run")
    n = renames(child(0, command(ref_run, tmp_path / "ref_next")))
    want_ledger = ledger_state(ledger_path(ref_run, "random", 0))
    assert [r[0] for r in want_ledger["steps"]] == [0] and want_ledger["pending"]
    want_run = folder_state(ref_run, leave_out=("logs", "locks"))
    want_next = folder_state(tmp_path / "ref_next")
    assert n > len(want_next)  # the training's files, then the next batch's export
    in_export = n - len(want_next) + 1  # the next batch is pending, its export begun
    for kill_at in (1, -1, in_export):  # in the step's training; just after its commit; in the export
        run, out = copy_run(base, tmp_path / f"run{kill_at}"), tmp_path / f"next{kill_at}"
        killed = child(kill_at, command(run, out))
        assert killed.returncode == -9, killed.stderr
        steps = [r[0] for r in ledger_state(ledger_path(run, "random", 0))["steps"]]
        assert steps == ([] if kill_at == 1 else [0])
        capsys.readouterr()
        assert main(command(run, out)) == 0
        said = capsys.readouterr().out
        assert ("step 0 is already in the ledger with these answers" in said) == (kill_at != 1), said
        assert ledger_state(ledger_path(run, "random", 0)) == want_ledger, f"killed at {kill_at}"
        assert folder_state(run, leave_out=("logs", "locks")) == want_run, f"killed at {kill_at}"
        assert folder_state(out) == want_next
    # once more, unkilled: the same, nothing changed; other answers to the committed batch are refused
    assert main(command(ref_run, tmp_path / "ref_next")) == 0
    assert "already in the ledger" in capsys.readouterr().out
    assert ledger_state(ledger_path(ref_run, "random", 0)) == want_ledger
    background = sorted(answers.glob("*.txt"))[1]  # a Background answer becomes an object
    template = (tmp_path / "batch" / "label_2" / background.name).read_text().split()
    background.write_text(" ".join([*template[:14], "0.20"]) + "\n")
    assert main(command(ref_run, tmp_path / "ref_next")) == 1
    assert "already in the ledger with other answers for 1 of its" in capsys.readouterr().err
    assert ledger_state(ledger_path(ref_run, "random", 0)) == want_ledger


def test_an_export_never_writes_through_a_planted_link(person_run, tmp_path, capsys):
    # the probe: query --export wrote through a link planted at label_2/<sample>.txt
    run, out = copy_run(person_run, tmp_path / "run"), tmp_path / "out"
    assert main(["active", "query", str(run), "--export", str(out)]) == 0
    victim = tmp_path / "victim.txt"
    victim.write_text("not frustal's")
    label = sorted((out / "label_2").glob("*.txt"))[0]
    label.unlink()
    label.symlink_to(victim)
    capsys.readouterr()
    assert main(["active", "query", str(run), "--export", str(out)]) == 1
    err = capsys.readouterr().err
    assert f"{label}: a symbolic link inside {out}" in err and "Traceback" not in err
    assert victim.read_text() == "not frustal's" and label.is_symlink()
