"""The torch-optimizer-after-EGL-render segfault stays fixed (in a fresh interpreter, as a user hits it)."""

import subprocess
import sys

SCRIPT = """
import torch
from april.envs import make
env = make("reach")
env.reset(seed=0)
img = env.render()
net = torch.nn.Linear(3, 1)
opt = torch.optim.Adam(net.parameters(), lr=1e-2)
loss = (net(torch.ones(4, 3)) - 1).pow(2).mean()
loss.backward()
opt.step()
print("trained", float(loss), img.shape)
"""


def test_render_then_build_optimizer_and_train_in_one_process():
    out = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, f"exit {out.returncode}: {out.stderr[-2000:]}"
    assert "trained" in out.stdout
