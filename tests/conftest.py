"""One torch thread per test process: the learners' small LSTMs only contend for 2 cores otherwise."""

import torch

torch.set_num_threads(1)
