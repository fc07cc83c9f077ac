"""The example of the README runs: DAE against eDAE on a user's own arrays."""
import subprocess
import sys
from pathlib import Path

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "own_arrays.py"


def test_the_own_arrays_example_trains_both_models_and_compares_them(tmp_path):
    p = subprocess.run([sys.executable, str(EXAMPLE), "--quick", "--plot", str(tmp_path / "f.png")],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    out = p.stdout
    assert "isotypic      C5:0 x2, C5:1 x2, C5:2 x2" in out
    lines = {line.split()[0]: line.split() for line in out.splitlines() if line.split()[:1] in (["dae"], ["edae"])}
    assert set(lines) == {"dae", "edae"}
    # The eDAE has 1/|G| of the free parameters of the DAE's layers between regular copies.
    assert int(lines["edae"][1]) < int(lines["dae"][1]) / 3
    error = float(out.split("max |predict(g x0) - g predict(x0)| = ")[1].split()[0])
    assert error < 1e-4
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        assert "matplotlib is not installed" in out
    else:
        assert (tmp_path / "f.png").stat().st_size > 1000
