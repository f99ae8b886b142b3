"""The example notebook executes end to end."""
import os
from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

ROOT = Path(__file__).resolve().parents[1]


def _execute(name, cwd):
    """Run examples/<name> in the working directory ``cwd`` with the repository on the kernel's
    path; the executed notebook, its code outputs and the error outputs (allow_errors: a
    failing cell is recorded in its outputs, with its traceback, instead of nbclient raising on
    the first one)."""
    nb = nbformat.read(ROOT / "examples" / name, as_version=4)
    env_path = os.environ.get("PYTHONPATH", "")
    os.environ["PYTHONPATH"] = str(ROOT) + (os.pathsep + env_path if env_path else "")
    try:
        NotebookClient(nb, timeout=300, kernel_name="python3", allow_errors=True,
                       resources={"metadata": {"path": str(cwd)}}).execute()
    finally:
        if env_path:
            os.environ["PYTHONPATH"] = env_path
        else:
            os.environ.pop("PYTHONPATH", None)
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])]
    errors = [o for o in outputs if o.get("output_type") == "error"]
    return outputs, errors


def _stream_text(outputs):
    return "".join(o.get("text", "") for o in outputs if o.get("output_type") == "stream")


@pytest.mark.slow
def test_walkthrough_notebook_executes(tmp_path):
    # from a directory that is not the repository's: the notebooks find what they read
    outputs, errors = _execute("analysis_walkthrough.ipynb", tmp_path)
    assert not errors, "\n".join(f"{o.get('ename')}: {o.get('evalue')}" for o in errors)
    assert "mass-constraint error" in _stream_text(outputs)


@pytest.mark.slow
def test_report_from_datasets_notebook_rebuilds_table_1(tmp_path):
    """The committed-data notebook rebuilds Table 1 of the study-depth report from the
    Datasets, replicate cases as window-by-window ensemble means with their replicate spread,
    within the fit's convergence tolerance (its own assert) and draws the centre-of-mass
    figure."""
    # from examples/, as `jupyter nbconvert --execute examples/...` run there does
    outputs, errors = _execute("report_from_datasets.ipynb", ROOT / "examples")
    assert not errors, "\n".join(f"{o.get('ename')}: {o.get('evalue')}" for o in errors)
    text = _stream_text(outputs)
    assert "largest relative difference from the report: tau" in text
    assert "replicate spread" in text
    assert any("image/png" in o.get("data", {}) for o in outputs)
