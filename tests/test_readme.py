"""The README's Python API example runs and does what it says (a real, non-zero gradient); the README
stays short, and every file (and section anchor) that it or a page of docs/ cites exists."""

import re
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
MAX_README_LINES = 200
# cited paths under these folders must exist
CHECKED = ("docs/", "benchmarks/", "notebooks/", "tests/", "quadswitch_jax/")
# cited before they exist (none now)
PENDING: set = set()
PAGES = [README, *sorted((ROOT / "docs").glob("*.md"))]


def test_readme_python_example_runs():
    """The example runs, with its batch shrunk to 8 variants (the README's own 1000-variant batch and call, which
    take the batch-last path, are tests/test_batch_last.py's); a variant of the batch equals its own single run
    (float64 here), and the gradient is real."""
    import dataclasses

    import quadswitch_jax as qs

    text = README.read_text()
    code = re.search(r"## Python API\n\n```python\n(.*?)```", text, re.S).group(1)
    assert "(1000, 3)" in code
    code = code.replace("(1000, 3)", "(8, 3)")  # a smaller batch keeps the test quick
    namespace = {}
    exec(compile(code, "README.md", "exec"), namespace)
    assert namespace["out"].metrics.max_abs_error.shape == (8, 4)
    scenario, config, masses = namespace["scenario"], namespace["config"], namespace["masses"]
    for i in (0, 7):
        one = qs.simulate(dataclasses.replace(scenario, vehicle=dataclasses.replace(scenario.vehicle, mass=masses[i])), config)
        np.testing.assert_allclose(np.asarray(namespace["out"].metrics.max_abs_error[i]), np.asarray(one.metrics.max_abs_error),
                                   rtol=1e-10)
    grad = np.asarray(namespace["grad_k1"])
    assert grad.shape == (3, 4) and np.all(np.isfinite(grad)) and np.abs(grad).sum() > 0


def test_readme_is_short():
    n = len(README.read_text().splitlines())
    assert n <= MAX_README_LINES, f"README.md has {n} lines; keep it <= {MAX_README_LINES} and move detail to docs/"


def _without_fences(text):
    """The text with fenced code blocks (also indented ones) removed: their content is not a citation."""
    return re.sub(r"^[ \t]*```.*?^[ \t]*```[^\n]*$", "", text, flags=re.S | re.M)


def _backtick_paths(text):
    """Repository-relative paths under CHECKED cited in inline code spans (`benchmarks/x.py --flag`)."""
    for span in re.findall(r"`([^`\n]+)`", _without_fences(text)):
        for token in span.split():
            token = token.strip("\"'(),;:")
            if token.startswith(CHECKED):
                yield token


def _links(text):
    """Targets of Markdown links and images, external ones left out."""
    for target in re.findall(r"\]\(([^)\s]+)\)", _without_fences(text)):
        if "://" not in target and not target.startswith("mailto:"):
            yield target


def _anchors(page: Path):
    """GitHub's heading anchors of a Markdown page: lower case, punctuation dropped, spaces to hyphens."""
    headings = re.findall(r"^#{1,6}[ \t]+(.+?)[ \t]*#*$", _without_fences(page.read_text()), re.M)
    return {re.sub(r"[^\w\- ]", "", h.strip().lower()).replace(" ", "-") for h in headings}


def _exists(rel: str) -> bool:
    if "*" in rel:
        return any(ROOT.glob(rel))
    return (ROOT / rel).exists()


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_cited_files_exist(page):
    text = page.read_text()
    missing = []
    for rel in _backtick_paths(text):  # code spans name paths from the repository root
        if rel not in PENDING and not _exists(rel):
            missing.append(rel)
    for target in _links(text):  # links resolve from the page's own folder
        path, _, anchor = target.partition("#")
        resolved = (page.parent / path).resolve() if path else page
        rel = resolved.relative_to(ROOT).as_posix() if resolved.is_relative_to(ROOT) else str(resolved)
        if rel in PENDING:
            continue
        if not resolved.exists():
            missing.append(target)
        elif anchor and resolved.suffix == ".md" and anchor not in _anchors(resolved):
            missing.append(f"{target} (no such heading)")
    assert not missing, f"{page.relative_to(ROOT)} cites what does not exist: {missing}"
