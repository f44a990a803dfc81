from __future__ import annotations

import subprocess
import sys


def test_the_public_api_imports_and_numpy_only_users_do_not_import_torch() -> None:
    code = (
        'import sys\n'
        'from deblursr_core import EVENT_DTYPE, make_events\n'
        'assert "torch" not in sys.modules, "events pulled in torch"\n'
        'from deblursr_core import Deblurrer, EDI, ModelConfig\n'
        'import deblursr_core\n'
        'missing = [n for n in deblursr_core.__all__ if not hasattr(deblursr_core, n)]\n'
        'assert not missing, missing\n'
    )
    subprocess.run([sys.executable, '-c', code], check=True)
