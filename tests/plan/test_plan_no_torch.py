import subprocess
import sys


def test_import_plan_does_not_import_torch() -> None:
    code = ("import radiant.plan, radiant.plan.figures, sys; "
            "assert 'torch' not in sys.modules, 'torch imported'; "
            "assert 'matplotlib' not in sys.modules, 'matplotlib imported eagerly'; "
            # scipy.spatial alone cost 0.55 s of a 100k-camera plan (radiant.plan.neighbours)
            "assert 'scipy.spatial' not in sys.modules, 'scipy.spatial imported'")
    subprocess.run([sys.executable, "-c", code], check=True)
