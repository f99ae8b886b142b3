"""Which run directories a report root holds."""
import os

import pytest

from analysis.report.discovery import find_run_dirs

pytestmark = pytest.mark.skipif(not hasattr(os, "symlink"), reason="needs symbolic links")


def _run(path):
    os.makedirs(path)
    open(os.path.join(path, "profiles.nc"), "w").close()


def test_a_root_of_links_to_runs_kept_elsewhere_finds_each_run_once(tmp_path):
    kept = tmp_path / "kept"
    _run(kept / "rho2_fL0.5_theta25")
    _run(kept / "ternary" / "L0.2_M0.1_H0.7_theta25")
    root = tmp_path / "root"
    _run(root / "rho3_fL0.5_theta25")
    os.symlink(kept / "rho2_fL0.5_theta25", root / "rho2_fL0.5_theta25")
    os.symlink(kept / "ternary", root / "ternary")
    # the same run twice under two names, and a link back up the tree
    os.symlink(kept / "rho2_fL0.5_theta25", root / "rho2_again")
    os.symlink(root, root / "ternary_loop")
    found = [os.path.relpath(d, root) for d in find_run_dirs(str(root))]
    # the first name in sorted order stands for a run reached twice
    assert sorted(found) == ["rho2_again", "rho3_fL0.5_theta25",
                             os.path.join("ternary", "L0.2_M0.1_H0.7_theta25")]


def test_index_paths_resolve_against_the_indexs_repository(tmp_path, monkeypatch):
    """Sweeps record run directories relative to the repository that holds the index; the
    report finds them from any working directory."""
    import os
    from analysis.report.discovery import index_directory
    repo = tmp_path / "repo"
    (repo / ".git").mkdir(parents=True)
    root = repo / "results" / "sweep"
    root.mkdir(parents=True)
    monkeypatch.chdir(tmp_path)  # not the repository
    assert index_directory("results/sweep/run_a", str(root)) == str(root / "run_a")
    assert index_directory(str(tmp_path / "elsewhere"), str(root)) == str(tmp_path / "elsewhere")
    # no repository above the index: the path is taken as the sweep wrote it (its cwd)
    lone = tmp_path / "lone"
    lone.mkdir()
    assert index_directory("run_b", str(lone)) == os.path.abspath("run_b")
