"""Settings for every test process; the helpers the test files share are in ``helpers.py``.

- one torch thread per test process: the learners' small LSTMs only contend for 2 cores otherwise;
- hypothesis keeps no example database (it would write ``.hypothesis/`` into the repository);
- the asserts of ``helpers.py`` are rewritten like those of the test files.
"""

import pytest
import torch
from hypothesis import settings

pytest.register_assert_rewrite("helpers")
torch.set_num_threads(1)
settings.register_profile("sb3_ctd", database=None)
settings.load_profile("sb3_ctd")
