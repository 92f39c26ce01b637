"""Lint as part of the suite: flake8 at 99 columns, and a module docstring on every file."""
import ast
from pathlib import Path
import subprocess
import sys

ROOT = Path(__file__).resolve().parents[1]


def _python_files():
    out = subprocess.run(['git', 'ls-files', '-co', '--exclude-standard', '*.py'], cwd=ROOT,
                         capture_output=True, text=True, check=True).stdout.split()
    return [ROOT / f for f in out if (ROOT / f).is_file()]


def test_flake8_clean():
    result = subprocess.run([sys.executable, '-m', 'flake8', '--max-line-length', '99',
                             *map(str, _python_files())], cwd=ROOT, capture_output=True,
                            text=True)
    assert result.returncode == 0, result.stdout + result.stderr


def test_every_module_has_a_docstring():
    missing = [str(f.relative_to(ROOT)) for f in _python_files()
               if ast.get_docstring(ast.parse(f.read_text())) is None]
    assert not missing, missing
