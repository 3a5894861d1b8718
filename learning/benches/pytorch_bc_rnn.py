"""The cpu preset's BC-RNN in PyTorch, for a side-by-side training-speed comparison with
`momart-learn bench-train` on the same machine (docs/learning.md, "Speed, measured").

The same network as learning/src/model (robomimic's conventions): per camera a light trunk of
three 4x4 stride-2 convs (32, 64, 64) with ReLU, a 1x1 conv to 32 keypoints, spatial softmax and
a linear layer to 64 features; the scan through Conv1d (32, k8 s4), (64, k4 s2), (64, k2 s1) and
a linear layer to 64; proprio (10); a 2-layer LSTM of 400; an actor MLP 300, 400; a 5-mode GMM
head over the 10-D action (tanh means, softplus scales + 0.01) and its negative log-likelihood;
Adam at 1e-4. Batch 8 windows x 10 steps of two 84x112 RGB crops (random data: the loader is
measured separately and is not the bottleneck).

    pip install torch
    python3 learning/benches/pytorch_bc_rnn.py [--steps 20] [--threads 2]

It prints the mean step time (forward, backward, update) and samples per second.
"""

import argparse
import time

import torch
from torch import nn
import torch.nn.functional as F


class SpatialSoftmax(nn.Module):
    def forward(self, maps):
        b, k, h, w = maps.shape
        attention = F.softmax(maps.reshape(b, k, h * w), dim=-1).reshape(b, k, h, w)
        xs = torch.linspace(-1, 1, w).reshape(1, 1, 1, w)
        ys = torch.linspace(-1, 1, h).reshape(1, 1, h, 1)
        return torch.stack([(attention * xs).sum((2, 3)), (attention * ys).sum((2, 3))], -1).reshape(b, 2 * k)


class ImageEncoder(nn.Module):
    def __init__(self):
        super().__init__()
        layers, channels = [], 3
        for out in (32, 64, 64):
            layers += [nn.Conv2d(channels, out, 4, 2, 1), nn.ReLU()]
            channels = out
        self.trunk = nn.Sequential(*layers)
        self.keypoints = nn.Conv2d(channels, 32, 1)
        self.out = nn.Linear(64, 64)
        self.softmax = SpatialSoftmax()

    def forward(self, x):
        return self.out(self.softmax(self.keypoints(self.trunk(x))))


class ScanEncoder(nn.Module):
    def __init__(self, rays=100):
        super().__init__()
        self.convs = nn.Sequential(
            nn.Conv1d(1, 32, 8, 4), nn.ReLU(), nn.Conv1d(32, 64, 4, 2), nn.ReLU(), nn.Conv1d(64, 64, 2, 1), nn.ReLU()
        )
        length = self.convs(torch.zeros(1, 1, rays)).shape[-1]
        self.out = nn.Linear(64 * length, 64)

    def forward(self, x):
        return self.out(self.convs(x.unsqueeze(1)).flatten(1))


class BcRnn(nn.Module):
    def __init__(self, modes=5, action_dim=10):
        super().__init__()
        self.head_camera, self.wrist_camera, self.scan = ImageEncoder(), ImageEncoder(), ScanEncoder()
        self.lstm = nn.LSTM(64 + 64 + 64 + 10, 400, num_layers=2, batch_first=True)
        self.actor = nn.Sequential(nn.Linear(400, 300), nn.ReLU(), nn.Linear(300, 400), nn.ReLU())
        self.means = nn.Linear(400, modes * action_dim)
        self.scales = nn.Linear(400, modes * action_dim)
        self.logits = nn.Linear(400, modes)
        self.modes, self.action_dim = modes, action_dim

    def loss(self, rgb, wrist, scan, proprio, actions):
        b, t = actions.shape[:2]
        features = torch.cat(
            [self.head_camera(rgb), self.wrist_camera(wrist), self.scan(scan), proprio], -1
        ).reshape(b, t, -1)
        out = self.actor(self.lstm(features)[0])
        means = torch.tanh(self.means(out)).reshape(b, t, self.modes, self.action_dim)
        scales = (F.softplus(self.scales(out)) + 0.01).reshape(b, t, self.modes, self.action_dim)
        logits = self.logits(out)
        components = torch.distributions.Independent(torch.distributions.Normal(means, scales), 1)
        mixture = torch.distributions.MixtureSameFamily(torch.distributions.Categorical(logits=logits), components)
        return -mixture.log_prob(actions).mean()


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--steps", type=int, default=20)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(1)
    model = BcRnn()
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-4)
    batch, seq = 8, 10
    n = batch * seq

    def data():
        crop = lambda: torch.rand(n, 3, 90, 120)[:, :, 3:87, 4:116].contiguous()
        return crop(), crop(), torch.rand(n, 100), torch.randn(n, 10), torch.rand(batch, seq, 10) * 1.8 - 0.9

    forward = backward = update = 0.0
    for i in range(args.steps + 2):
        inputs = data()
        t0 = time.perf_counter()
        loss = model.loss(*inputs)
        t1 = time.perf_counter()
        optimizer.zero_grad()
        loss.backward()
        t2 = time.perf_counter()
        optimizer.step()
        t3 = time.perf_counter()
        if i >= 2:
            forward, backward, update = forward + t1 - t0, backward + t2 - t1, update + t3 - t2
    step = (forward + backward + update) / args.steps
    weights = sum(p.numel() for p in model.parameters())
    print(f"PyTorch {torch.__version__}, BcRnn, {weights} weights, batch {batch} x {seq} steps, {args.steps} steps, {args.threads} threads:")
    print(
        f"  training step: {1e3 * step:.1f} ms (forward {1e3 * forward / args.steps:.1f}, "
        f"backward {1e3 * backward / args.steps:.1f}, update {1e3 * update / args.steps:.1f}), {n / step:.0f} samples/s"
    )


if __name__ == "__main__":
    main()
