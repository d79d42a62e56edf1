"""The dataset snippets in docs/data.md run as written against a small dataset."""
import re
from pathlib import Path

import pytest

from lab.fixtures import make_synthetic_dataset
from shared.workspace import grid_postures

DOC = Path(__file__).resolve().parents[2] / "docs" / "data.md"


def _snippets():
    return re.findall(r"```python\n(.*?)```", DOC.read_text(), flags=re.S)


def test_docs_have_the_three_dataframe_libraries():
    text = "\n".join(_snippets())
    for lib in ("pandas", "polars", "duckdb", "shared.dataset"):
        assert lib in text


@pytest.mark.parametrize("index", range(4))
def test_snippet_runs(tmp_path, index, capsys):
    ds = tmp_path / "ds"
    make_synthetic_dataset(ds, grid_postures(2, seed=1), payload_kg=1.0, noise_std_nm=0.01, seed=1)
    exec(compile(_snippets()[index], f"docs/data.md snippet {index}", "exec"), {"DATASET": str(ds)})
    assert capsys.readouterr().out.strip()
