"""The example in README.md runs and prints the audit it claims."""

import contextlib
import io
import re
from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"


def test_readme_example_runs_and_its_audit_is_clean() -> None:
    text = README.read_text(encoding="utf-8")
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert blocks, "README.md has no python example"
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        exec(compile(blocks[0], "README.md", "exec"), {})
    first_line = out.getvalue().splitlines()[0]
    assert first_line == (
        "{'constraint_violations': 0, 'solver_failures': 0, 'estimator_excluded_truth': None, "
        "'slack_steps': 0, 'set_growth_steps': 0, 'parameter_outside_prior': None, "
        "'disturbance_outside_set': None, 'parameter_rate_exceeded': None}"
    )
    assert first_line in text  # the README shows what the example really prints


def test_readme_figures_are_committed_small_png_files() -> None:
    text = README.read_text(encoding="utf-8")
    images = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", text)
    assert images, "README.md shows no figure"
    for image in images:
        path = README.parent / image
        assert path.is_file(), image
        assert path.read_bytes().startswith(b"\x89PNG\r\n\x1a\n"), image
        assert path.stat().st_size < 200_000, image  # keeps the repository small
