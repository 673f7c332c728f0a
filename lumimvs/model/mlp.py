"""The fully connected stacks of the network's branches: how they are built and initialised
(``mlp``), and the same stack read back as data (``MLPLayers``, for evaluators of the function)."""

from __future__ import annotations

from dataclasses import dataclass

from torch import nn


def mlp(in_dim: int, widths: tuple[int, ...], out_dim: int | None, slope: float) -> nn.Sequential:
    """fc layers ``in_dim -> widths... [-> out_dim]``, LeakyReLU after every layer but an ``out_dim`` one.

    With ``out_dim=None`` the last layer of ``widths`` is followed by an activation too (it feeds
    a concatenation inside the branch, not the branch output).
    """
    layers: list[nn.Module] = []
    d = in_dim
    for w in widths:
        lin = nn.Linear(d, w)
        # He init for LeakyReLU keeps the activation scale through 9 layers (PyTorch's default
        # shrinks it by ~sqrt(3) per layer); biases start at 0.
        nn.init.kaiming_normal_(lin.weight, a=slope, nonlinearity="leaky_relu")
        nn.init.zeros_(lin.bias)
        layers += [lin, nn.LeakyReLU(slope)]
        d = w
    if out_dim is not None:
        lin = nn.Linear(d, out_dim)
        nn.init.xavier_normal_(lin.weight)
        nn.init.zeros_(lin.bias)
        layers.append(lin)
    return nn.Sequential(*layers)


@dataclass(frozen=True)
class MLPLayers:
    """An MLP of ``mlp`` as data: its fc layers in order, the LeakyReLU slope, and whether the
    last fc layer is activated too (every other one is)."""

    linears: tuple[nn.Linear, ...]
    slope: float
    act_last: bool

    @classmethod
    def of(cls, seq: nn.Sequential) -> MLPLayers:
        mods = list(seq)
        linears = tuple(m for m in mods if isinstance(m, nn.Linear))
        acts = [m for m in mods if isinstance(m, nn.LeakyReLU)]
        act_last = bool(mods) and isinstance(mods[-1], nn.LeakyReLU)
        expected = [x for lin in linears for x in (lin, "act")][: 2 * len(linears) - (not act_last)]
        got = [m if isinstance(m, nn.Linear) else "act" for m in mods]
        if got != expected or len({a.negative_slope for a in acts}) > 1:
            raise ValueError(f"not an MLP of fc layers each followed by one LeakyReLU: {seq}")
        return cls(linears, float(acts[0].negative_slope) if acts else 0.0, act_last)
