"""Every ```python block of docs/tutorial.md runs, in order, in one namespace."""
import re
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

TUTORIAL = Path(__file__).resolve().parents[1] / "docs" / "tutorial.md"


def test_tutorial_code_runs(tmp_path, monkeypatch, recwarn):
    blocks = re.findall(r"```python\n(.*?)```", TUTORIAL.read_text(), re.S)
    assert len(blocks) >= 5
    monkeypatch.chdir(tmp_path)
    scope = {"__name__": "tutorial"}
    for i, block in enumerate(blocks):
        exec(compile(block, f"{TUTORIAL}:block{i}", "exec"), scope)
    # what the text claims
    k = scope["k"]
    assert k["responses"].shape[1] == 4 and k["elongation"].min() > 1.5
    assert scope["dataset"][0].albo_weight.shape[1] == 8
    folders = [f for f in Path(scope["root"]).iterdir() if f.name.startswith("processed_")]
    assert len(folders) == 2  # one processed folder per pre-transform recipe
    assert (Path(scope["root"]) / "cyl.png").stat().st_size > 1000
    assert all(v.shape[1] == 32 for v in scope["outs"].values())
    # the refinement example repairs the one-edge errors it plants
    assert (scope["pred"] == scope["truth"]).mean() < 0.8
    assert (scope["refined"] == scope["truth"]).mean() > 0.99
    # switching recipes rebuilt without PyG's "pre_transform differs" warning
    assert not [w for w in recwarn if "pre_transform" in str(w.message)]
