"""Where the tests find the real recordings (recorded by others with physical cameras; not in the
repository): the folder named by DEBLURSR_REAL_DATA (unset: the default folder beside the clone,
``REAL_DATA`` below). Tests that need one skip, saying how to point the variable at the recordings, where the
folder or the file is missing (docs/DATA.md lists the files).
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

__all__ = ['ENV', 'REAL_DATA', 'needs', 'real', 'skip_reason']

ENV = 'DEBLURSR_REAL_DATA'
_REPO = Path(__file__).resolve().parents[1]
REAL_DATA = Path(os.environ.get(ENV) or _REPO.parent / 'shared' / 'data' / 'real').resolve()


def real(*parts: str) -> Path:
    """A path inside the real recordings' folder (it may not exist)."""
    return REAL_DATA.joinpath(*parts)


def skip_reason(path: Path) -> str:
    return (
        f'real recording {path} not found: set {ENV} to the folder that holds '
        'davis346_aedat4/ and ros_event_camera_py/ (docs/DATA.md, "Real recordings")'
    )


def needs(path: Path) -> pytest.MarkDecorator:
    """Skip the test where ``path`` is missing, saying how to set DEBLURSR_REAL_DATA."""
    return pytest.mark.skipif(not path.exists(), reason=skip_reason(path))
