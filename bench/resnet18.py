"""The fixed yardstick of the CPU benchmarks: a ResNet-18 forward pass (He et al., CVPR 2016),
the torchvision layout in plain torch (torchvision is not a dependency), random weights, eval
mode, batch 1, 224 x 224.

Absolute times move with the machine and with whatever else runs on it; a ratio to this pass,
measured in the same process and interleaved with the case it divides, moves far less, so the
targets are written as ratios (bench/bench_ratio.py).
"""

from __future__ import annotations

import torch
from torch import nn

__all__ = ['BasicBlock', 'ResNet18', 'Yardstick', 'resnet18_input']


class BasicBlock(nn.Module):
    """Two 3x3 convolutions with batch norm and a residual; a 1x1 strided projection where the
    shape changes (torchvision's BasicBlock, expansion 1)."""

    def __init__(self, inplanes: int, planes: int, stride: int = 1) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(inplanes, planes, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(planes)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = nn.Conv2d(planes, planes, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(planes)
        self.downsample: nn.Module | None = None
        if stride != 1 or inplanes != planes:
            self.downsample = nn.Sequential(
                nn.Conv2d(inplanes, planes, 1, stride, bias=False), nn.BatchNorm2d(planes)
            )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return self.relu(out + identity)


class ResNet18(nn.Module):
    """conv 7x7/2, bn, relu, maxpool 3x3/2, four stages of two BasicBlocks (64, 128, 256, 512
    channels; stride 2 from the second on), global average pool, fc to 1000 classes: 11.7 M
    parameters, 1.8 GFLOP at 224 x 224."""

    def __init__(self, num_classes: int = 1000) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(3, 64, 7, 2, 3, bias=False)
        self.bn1 = nn.BatchNorm2d(64)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, 2, 1)
        widths, inplanes, stages = (64, 128, 256, 512), 64, []
        for index, planes in enumerate(widths):
            stride = 1 if index == 0 else 2
            stages.append(
                nn.Sequential(BasicBlock(inplanes, planes, stride), BasicBlock(planes, planes))
            )
            inplanes = planes
        self.layer1, self.layer2, self.layer3, self.layer4 = stages
        self.avgpool = nn.AdaptiveAvgPool2d(1)
        self.fc = nn.Linear(512, num_classes)
        for module in self.modules():  # torchvision's initialization
            if isinstance(module, nn.Conv2d):
                nn.init.kaiming_normal_(module.weight, mode='fan_out', nonlinearity='relu')

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # (B, 3, 224, 224) -> (B, 1000)
        x = self.maxpool(self.relu(self.bn1(self.conv1(x))))
        x = self.layer4(self.layer3(self.layer2(self.layer1(x))))
        return self.fc(torch.flatten(self.avgpool(x), 1))


def resnet18_input(seed: int = 0) -> torch.Tensor:
    """The reference input: one random 3 x 224 x 224 image."""
    return torch.randn(1, 3, 224, 224, generator=torch.Generator().manual_seed(seed))


class Yardstick:
    """ResNet-18's forward time on one thread, for a bench whose cases run in other processes
    (bench_node.py): measured in the bench's process between its runs, so that each run says
    how fast the machine was then."""

    def __init__(self) -> None:
        self.net = ResNet18().eval()
        self.image = resnet18_input()

    def ms(self, passes: int = 15) -> float:
        """The median of ``passes`` forward passes, after two unmeasured, on one torch thread."""
        import statistics
        import time

        kept = torch.get_num_threads()
        torch.set_num_threads(1)
        try:
            times = []
            with torch.inference_mode():
                for k in range(passes + 2):
                    start = time.perf_counter()
                    self.net(self.image)
                    if k >= 2:
                        times.append(time.perf_counter() - start)
            return 1e3 * statistics.median(times)
        finally:
            torch.set_num_threads(kept)
