"""The README's Python API example runs and does what it says (a real, non-zero gradient)."""

import re
from pathlib import Path

import numpy as np


def test_readme_python_example_runs():
    text = (Path(__file__).resolve().parent.parent / "README.md").read_text()
    code = re.search(r"## Python API\n\n```python\n(.*?)```", text, re.S).group(1)
    code = code.replace("(1000, 3)", "(8, 3)")  # a smaller batch keeps the test quick
    namespace = {}
    exec(compile(code, "README.md", "exec"), namespace)
    assert namespace["out"].metrics.max_abs_error.shape == (8, 4)
    grad = np.asarray(namespace["grad_k1"])
    assert grad.shape == (3, 4) and np.all(np.isfinite(grad)) and np.abs(grad).sum() > 0
