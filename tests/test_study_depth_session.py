"""runs/sweeps/study_depth_session.sh on a scratch checkout: what a fresh or recovered machine
resumes from, and what lands."""
import json
import os
import shutil
import subprocess

import pytest

SCRIPT = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                      "runs", "sweeps", "study_depth_session.sh")

pytestmark = pytest.mark.skipif(shutil.which("bash") is None, reason="needs bash")


def _run_dir(path, state, step, checkpoint=True):
    os.makedirs(path, exist_ok=True)
    with open(os.path.join(path, "status.json"), "w") as fh:
        json.dump({"state": state, "step": step}, fh, indent=2)
    with open(os.path.join(path, "profiles.nc"), "w") as fh:
        fh.write(f"profiles at step {step}")
    if checkpoint:
        with open(os.path.join(path, "checkpoint.npz"), "w") as fh:
            fh.write(f"checkpoint at step {step}")


@pytest.fixture
def checkout(tmp_path):
    root = tmp_path / "repo"
    os.makedirs(root / "runs" / "sweeps")
    shutil.copy(SCRIPT, root / "runs" / "sweeps")
    keep = root / "results" / "in_progress" / "study_depth"
    _run_dir(keep / "slow", "running", 100)
    _run_dir(keep / "ternary" / "t1", "running", 50)
    os.makedirs(root / "results" / "study_depth")
    return root


def _sh(root, wt, *args):
    env = {**os.environ, "STUDY_WORKTREE": str(wt)}
    return subprocess.run(["bash", str(root / "runs" / "sweeps" / "study_depth_session.sh"),
                           *args], env=env, capture_output=True, text=True, check=True).stdout


def test_a_recovered_worktree_without_checkpoints_resumes_from_the_committed_ones(
        checkout, tmp_path):
    wt = tmp_path / "wt"
    sub = wt / "results" / "study_depth"
    # carried without its ignored files: a newer status and profile, but no checkpoint
    _run_dir(sub / "slow", "running", 900, checkpoint=False)
    _run_dir(sub / "ternary" / "t1", "running", 700)  # this one kept its checkpoint
    (sub / "slow" / ".sweep.lock").write_text("")
    out = _sh(checkout, wt, "resume", "--no-start")
    assert "resuming slow from its committed checkpoint" in out
    assert (sub / "slow" / "checkpoint.npz").read_text() == "checkpoint at step 100"
    assert json.loads((sub / "slow" / "status.json").read_text())["step"] == 100
    assert (sub / "slow" / "profiles.nc").read_text() == "profiles at step 100"
    # a run with its own checkpoint goes on from it, and dead locks go
    assert (sub / "ternary" / "t1" / "checkpoint.npz").read_text() == "checkpoint at step 700"
    assert not (sub / "slow" / ".sweep.lock").exists()


def test_land_copies_finished_runs_without_their_resume_files(checkout, tmp_path):
    wt = tmp_path / "wt"
    sub = wt / "results" / "study_depth"
    _run_dir(sub / "slow", "finished", 1200)
    _run_dir(sub / "ternary" / "t1", "running", 700)
    out = _sh(checkout, wt, "land")
    assert out.split() == ["landed", "slow"]
    landed = checkout / "results" / "study_depth" / "slow"
    assert json.loads((landed / "status.json").read_text())["state"] == "finished"
    assert not (landed / "checkpoint.npz").exists()
    # its committed in-flight copy is no longer in flight
    assert not (checkout / "results" / "in_progress" / "study_depth" / "slow").exists()
    assert not (checkout / "results" / "study_depth" / "ternary").exists()


def test_land_keeps_the_sweep_indexes_paths_relative_to_the_repository(checkout, tmp_path):
    """The sweep at the study's commit writes absolute paths into ROOT/index.json and
    index.csv: the worktree's, and in an index carried over from an earlier machine, that
    machine's checkout. Landed, each is cut before its results/ or runs/."""
    wt = tmp_path / "wt"
    sub = wt / "results" / "study_depth"
    _run_dir(sub / "slow", "finished", 1200)
    run = f"{wt}/results/study_depth/slow"
    (sub / "index.json").write_text(json.dumps({
        "sweep": f"{wt}/runs/sweeps/study_depth.toml", "root": f"{wt}/results/study_depth",
        "runs": {"slow": {"directory": run, "output": f"{run}/profiles.nc",
                          "log": f"{run}/sweep.log", "host": "vm"}}}, indent=2) + "\n")
    os.makedirs(sub / "replicates")
    (sub / "replicates" / "index.csv").write_text(
        "name,status,output,error\n"
        "a,finished,/work/sd2/results/study_depth/replicates/a/profiles.nc,\n"
        "b,queued,/elsewhere/x/results/study_depth/replicates/b/results/profiles.nc,\n")
    _sh(checkout, wt, "land")
    doc = json.loads((checkout / "results" / "study_depth" / "index.json").read_text())
    assert doc["sweep"] == "runs/sweeps/study_depth.toml"
    assert doc["root"] == "results/study_depth"
    assert doc["runs"]["slow"] == {"directory": "results/study_depth/slow",
                                   "output": "results/study_depth/slow/profiles.nc",
                                   "log": "results/study_depth/slow/sweep.log", "host": "vm"}
    rows = (checkout / "results" / "study_depth" / "replicates" / "index.csv").read_text()
    assert rows.splitlines()[1:] == [
        "a,finished,results/study_depth/replicates/a/profiles.nc,",
        # the shortest prefix goes: a results/ further in stays
        "b,queued,results/study_depth/replicates/b/results/profiles.nc,"]
    assert str(tmp_path) not in rows + json.dumps(doc)


def _git(root, *args):
    return subprocess.run(["git", "-C", str(root), *args], capture_output=True, text=True,
                          check=True).stdout


def _fake_sweep(sub, reflog, body):
    """Source of a stand-in for the sweep: ``write(run, state, step)`` writes a run's files
    whole and renames them into place, as the runner does (taichi_chute.io: a copy taken
    mid-write would otherwise catch an empty file); ``saves()`` counts the checkout's commits
    since its first. ``body`` drives them."""
    import textwrap
    return textwrap.dedent(f"""
        import json, os, time
        sub, reflog = {str(sub)!r}, {str(reflog)!r}
        def write(run, state, step):
            os.makedirs(os.path.join(sub, run), exist_ok=True)
            for name, text in (("checkpoint.npz", f"checkpoint at step {{step}}"),
                               ("profiles.nc", f"profiles at step {{step}}"),
                               ("status.json", json.dumps({{"state": state, "step": step}}))):
                path = os.path.join(sub, run, name)
                with open(path + ".tmp", "w") as fh:
                    fh.write(text)
                os.replace(path + ".tmp", path)
        def saves():
            with open(reflog) as fh:
                return len(fh.readlines()) - 1
    """) + textwrap.dedent(body)


@pytest.fixture
def repo(checkout):
    _git(checkout, "init", "-q")
    _git(checkout, "config", "user.email", "t@example.org")
    _git(checkout, "config", "user.name", "t")
    (checkout / "notes.txt").write_text("a")
    _git(checkout, "add", "-A")
    _git(checkout, "add", "-f", "results")
    _git(checkout, "commit", "-q", "-m", "start")
    return checkout


def test_save_commits_the_study_paths_only_and_autosave_stops_with_the_sweep(repo, tmp_path):
    wt = tmp_path / "wt"
    sub = wt / "results" / "study_depth"
    _run_dir(sub / "slow", "running", 300)
    _run_dir(sub / "ternary" / "t1", "finished", 800)
    (repo / "notes.txt").write_text("staged, not the study's")
    _git(repo, "add", "notes.txt")
    # no sweep runs in this worktree: one save after the first interval, then it stops
    out = _sh(repo, wt, "autosave", "0.002")
    assert "no sweep runs" in out and "landed ternary/t1" in out and "saved slow" in out
    committed = _git(repo, "show", "--stat", "--format=%s", "HEAD")
    assert "after the sweep stopped" in committed
    assert "notes.txt" not in committed
    assert _git(repo, "diff", "--cached", "--name-only").split() == ["notes.txt"]
    keep = "results/in_progress/study_depth"
    assert _git(repo, "show", f"HEAD:{keep}/slow/checkpoint.npz") == "checkpoint at step 300"
    # the landed run left the in-flight copies, in the commit too
    assert "t1" not in _git(repo, "ls-tree", "-r", "--name-only", "HEAD", keep)
    assert "nothing to commit" in _sh(repo, wt, "save")


def test_autosave_refuses_a_bad_interval(checkout, tmp_path):
    env = {**os.environ, "STUDY_WORKTREE": str(tmp_path / "wt")}
    r = subprocess.run(["bash", str(checkout / "runs" / "sweeps" / "study_depth_session.sh"),
                        "autosave", "0"], env=env, capture_output=True, text=True)
    assert r.returncode == 2 and "MINUTES must be a positive number" in r.stderr


@pytest.mark.skipif(not os.path.isdir("/proc/self/fd") or shutil.which("pgrep") is None,
                    reason="needs Linux /proc and pgrep")
def test_resume_returns_at_once_and_the_sweep_holds_no_descriptor_of_its_caller(
        checkout, tmp_path, wait_for):
    import select
    import stat

    wt = tmp_path / "wt"
    _run_dir(wt / "results" / "study_depth" / "slow", "running", 300)
    fake = tmp_path / "bin"
    fake.mkdir()
    (fake / "python").write_text("#!/bin/sh\nexec sleep 47.25\n")  # stands in for the sweep
    (fake / "python").chmod(stat.S_IRWXU)
    r_end, w_end = os.pipe()
    env = {**os.environ, "STUDY_WORKTREE": str(wt), "PATH": f"{fake}:{os.environ['PATH']}"}
    try:
        p = subprocess.Popen(["bash", str(checkout / "runs" / "sweeps" / "study_depth_session.sh"),
                              "resume"], env=env, stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True, pass_fds=(w_end,))
        os.close(w_end)
        # its output ends when the script does, not when the sweep it started stops
        out, _ = p.communicate(timeout=20)
        assert p.returncode == 0 and "sweep started" in out
        ready, _, _ = select.select([r_end], [], [], 5.0)
        assert ready and os.read(r_end, 1) == b""
        # and the sweep runs inside the worktree; the job closes the caller's descriptors
        # before it execs setsid, nohup and the sweep, so under load the pipe can report closed
        # before the sweep's process exists: look for it for a while
        pids = wait_for(lambda: subprocess.run(["pgrep", "-f", "sleep 47.25"],
                                               capture_output=True, text=True).stdout.split(),
                        10, "the sweep's process")
        assert all(os.path.realpath(f"/proc/{q}/cwd") == os.path.realpath(wt)
                            for q in pids)
    finally:
        os.close(r_end)
        subprocess.run(["pkill", "-f", "sleep 47.25"], check=False)


def test_resume_lets_a_recovered_worktree_carry_its_checkpoints(repo, tmp_path):
    # the worktree is a real git worktree here: git itself tells what is ignored
    wt = tmp_path / "wt"
    _git(repo, "worktree", "add", "-q", "--detach", str(wt), "HEAD")
    (repo / ".gitignore").write_text("results/**/checkpoint.npz\n")
    (wt / ".gitignore").write_text("results/**/checkpoint.npz\n")
    _run_dir(wt / "results" / "study_depth" / "slow", "running", 300)
    ckpt = "results/study_depth/slow/checkpoint.npz"
    assert subprocess.run(["git", "-C", str(wt), "check-ignore", "-q", ckpt]).returncode == 0
    _sh(repo, wt, "resume", "--no-start")
    # check-ignore exits 1 for a path that is not ignored
    assert subprocess.run(["git", "-C", str(wt), "check-ignore", "-q", ckpt]).returncode == 1
    assert ckpt in _git(wt, "status", "--porcelain", "--untracked-files=all")


def test_resume_gives_the_worktree_this_checkouts_sweep_files(checkout, tmp_path):
    """The worktree's code stays at the study's commit, but its sweep files are this
    checkout's: a run carried on under a newer sweep file (a lifted steady-state stop) would be
    refused under the commit's own."""
    sweeps = checkout / "runs" / "sweeps"
    (sweeps / "study_depth.toml").write_text("# the study\n")
    (sweeps / "study_depth_ternary.toml").write_text('"time.stop_at_steady" = false\n')
    wt = tmp_path / "wt"
    _run_dir(wt / "results" / "study_depth" / "slow", "running", 300)
    os.makedirs(wt / "runs" / "sweeps")
    (wt / "runs" / "sweeps" / "study_depth_ternary.toml").write_text(
        '"time.stop_at_steady" = true\n')
    _sh(checkout, wt, "resume", "--no-start")
    for name in ("study_depth.toml", "study_depth_ternary.toml"):
        assert (wt / "runs" / "sweeps" / name).read_text() == (sweeps / name).read_text()


@pytest.mark.skipif(not os.path.isdir("/proc/self/fd") or shutil.which("pgrep") is None,
                    reason="needs Linux /proc and pgrep")
def test_autosave_amends_its_own_commit_but_never_a_landing(repo, tmp_path):
    import sys

    wt = tmp_path / "wt"
    sub = wt / "results" / "study_depth"
    _run_dir(sub / "slow", "running", 0)
    reflog = repo / ".git" / "logs" / "HEAD"
    # stands in for the sweep: its command line names it and it runs inside the worktree; it
    # advances the run under way, lets a second run finish once autosave has saved twice, and
    # stops after two saves more
    fake = _fake_sweep(sub, reflog, """
        step = 0
        while saves() < 5 and step < 3000:  # bounded by steps, not by the clock
            step += 1
            write("slow", "running", step)
            if saves() >= 2 and not os.path.exists(os.path.join(sub, "done")):
                write("done", "finished", 500)
            time.sleep(0.02)
    """)
    sweep = subprocess.Popen([sys.executable, "-c", fake, "taichi_chute.sweep"], cwd=wt)
    try:
        out = _sh(repo, wt, "autosave", "0.003")
    finally:
        sweep.kill()
    assert sweep.wait(timeout=10) is not None
    assert "no sweep runs" in out and "landed done" in out
    subjects = _git(repo, "log", "--format=%s").splitlines()
    # start, the autosaves before the landing as one commit, the landing, and the autosaves
    # after it as one more; the reflog keeps the amended ones
    assert len(subjects) == 4, subjects
    assert subjects[-1] == "start"
    assert "checkpoints of the runs under way" in subjects[2]
    assert subjects[1].endswith("; landed done")
    actions = [line.split("\t")[1] for line in reflog.read_text().splitlines()]
    assert sum(a.startswith("commit (amend)") for a in actions) >= 2, actions
    keep = "results/in_progress/study_depth/slow/checkpoint.npz"
    # each commit holds the newest checkpoint of its time, not the first one autosave saw
    first = int(_git(repo, "show", f"HEAD~2:{keep}").split()[-1])
    last = int(_git(repo, "show", f"HEAD:{keep}").split()[-1])
    assert 1 < first < last
    # a later process never amends an earlier one's commit
    _run_dir(sub / "slow", "running", last + 1)
    _sh(repo, wt, "save")
    assert len(_git(repo, "log", "--format=%s").splitlines()) == 5


def test_autosave_never_replaces_a_commit_made_while_it_amends(repo, tmp_path):
    """A commit that lands between autosave's look at HEAD and its amend survives: the amend
    is a compare-and-swap on the branch, and the autosave becomes a commit of its own."""
    import stat
    import sys
    import textwrap

    wt = tmp_path / "wt"
    sub = wt / "results" / "study_depth"
    _run_dir(sub / "slow", "running", 0)
    reflog = repo / ".git" / "logs" / "HEAD"
    # a git that, the first time autosave amends, first lets someone else commit: the window
    # between looking at HEAD and moving it
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    marker = tmp_path / "raced"
    wrapper = bin_dir / "git"
    wrapper.write_text(textwrap.dedent(f"""\
        #!/usr/bin/env bash
        real={shutil.which("git")!r}
        case " $* " in *" commit-tree "*|*" --amend "*) amending=1 ;; *) amending=0 ;; esac
        if [ $amending = 1 ] && [ ! -e {str(marker)!r} ]; then
          touch {str(marker)!r}
          echo "someone else's work" > {str(repo / "notes.txt")!r}
          "$real" -C {str(repo)!r} commit -q -m mine -- notes.txt
        fi
        exec "$real" "$@"
    """))
    wrapper.chmod(wrapper.stat().st_mode | stat.S_IEXEC)
    fake = _fake_sweep(sub, reflog, """
        step = 0
        while saves() < 5 and step < 3000:  # bounded by steps, not by the clock
            step += 1
            write("slow", "running", step)
            time.sleep(0.02)
    """)
    sweep = subprocess.Popen([sys.executable, "-c", fake, "taichi_chute.sweep"], cwd=wt)
    env = {**os.environ, "STUDY_WORKTREE": str(wt),
           "PATH": f"{bin_dir}{os.pathsep}{os.environ['PATH']}"}
    try:
        out = subprocess.run(["bash", str(repo / "runs" / "sweeps" / "study_depth_session.sh"),
                              "autosave", "0.003"], env=env, capture_output=True, text=True,
                             check=True).stdout
    finally:
        sweep.kill()
    sweep.wait(timeout=10)
    assert marker.exists(), out
    subjects = _git(repo, "log", "--format=%s").splitlines()
    assert "mine" in subjects, subjects
    assert _git(repo, "show", "HEAD:notes.txt") == "someone else's work\n"
    # the autosave it raced stayed below it, and the one that raced it went on top
    mine = subjects.index("mine")
    assert 0 < mine < len(subjects) - 2, subjects
    assert "checkpoints of the runs under way" in subjects[mine + 1]
    assert subjects[mine - 1].startswith("results: study_depth"), subjects
    keep = "results/in_progress/study_depth/slow/checkpoint.npz"
    below = int(_git(repo, "show", f"HEAD~{mine + 1}:{keep}").split()[-1])
    assert below < int(_git(repo, "show", f"HEAD:{keep}").split()[-1])
