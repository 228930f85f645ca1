"""The README's ten-line API example runs as written."""

from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"


def test_readme_example_runs():
    text = README.read_text()
    code = text.split("## Ten lines", 1)[1].split("```python", 1)[1].split("```", 1)[0]
    scope: dict = {}
    exec(compile(code, "README.md", "exec"), scope)
    assert scope["traj"].pos.shape == (500, 3)
    assert scope["final"].pos.shape == (4096, 3)
    assert float(scope["g"]) > 0  # more thrust coefficient: higher at the end
