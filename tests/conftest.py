import os
from pathlib import Path

import pytest

# pygame-ce 2.5's "dummy" video driver renders blank frames; SDL's "offscreen" driver draws them.
os.environ["SDL_VIDEODRIVER"] = "offscreen"

SHARED_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"


@pytest.fixture
def shared_data() -> Path:
    if not SHARED_DATA.is_dir():
        pytest.skip(f"real data samples not found at {SHARED_DATA}")
    return SHARED_DATA
