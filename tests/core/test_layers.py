"""The layer order (pyproject.toml [tool.importlinter]) holds: lint-imports keeps every contract."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
RUN_LINT_IMPORTS = "import sys; from importlinter.cli import lint_imports_command; sys.exit(lint_imports_command())"


def test_import_contracts_are_kept() -> None:
    proc = subprocess.run([sys.executable, "-c", RUN_LINT_IMPORTS, "--no-cache"], cwd=ROOT, capture_output=True,
                          text=True, check=False)
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-2000:]
    import re

    m = re.search(r"(\d+) kept, (\d+) broken", proc.stdout)
    assert m is not None and int(m.group(1)) >= 2 and m.group(2) == "0", proc.stdout[-2000:]
