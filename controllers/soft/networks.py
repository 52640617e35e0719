"""Learned inverse models of the soft arm: pose → CC parameters (paper §4, eqs. 14–17).

Two models share one network class:

- **pure NN**: ``û = f(y)`` maps the measured tip pose ``y`` (x, y, z, yaw, pitch, roll; m, rad)
  straight to the six CC parameters ``u``;
- **hybrid (CC + NN)**: ``û = f_cc⁻¹(y) + f(y)``, where ``f_cc⁻¹`` is a CC-model prior and ``f`` is
  trained on the residual ``e = u − f_cc⁻¹(y)`` (eq. 15–16).

The prior is selectable (:class:`CCPrior`): ``"fixed"`` is the paper's linearised step at a fixed
reference configuration, ``Δu = J⁺(y_fixed)(y − y_fixed)`` (eq. 17); ``"ik"`` is the full iterative
CC inverse kinematics. Both are plain numpy callables from :mod:`controllers.soft.ik`; the
network never sees them, it only learns what they miss.

The network is an MLP with hidden layers 256-512-512-256 and ReLU (paper §4.3), trained with MSE on
*normalised* inputs and outputs (zero mean, unit std per column over the training split), so the
metre-sized lengths and radian-sized angles weigh alike. The normalisation is stored in the
module's buffers and so travels with its state dict in every checkpoint.

Angles. Outputs flagged in ``angle_mask`` (the bending-plane angles α) live on a circle; residuals
and predictions are wrapped to (−π, π].
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

POSE_SIZE = 6
CC_SIZE = 6


def wrap_angle(angle: np.ndarray) -> np.ndarray:
    """Wrap angles (any shape, rad) to (−π, π]."""
    wrapped = np.mod(np.asarray(angle, dtype=float) + np.pi, 2 * np.pi) - np.pi
    return np.where(wrapped == -np.pi, np.pi, wrapped)


def _check_mask(angle_mask: Sequence[bool]) -> np.ndarray:
    mask = np.asarray(angle_mask, dtype=bool)
    if mask.shape != (CC_SIZE,):
        raise ValueError(f"angle_mask must have shape ({CC_SIZE},), got {mask.shape}")
    return mask


def residual_targets(q: np.ndarray, q_prior: np.ndarray, angle_mask: Sequence[bool]) -> np.ndarray:
    """The residual the hybrid's network learns, ``e = u − u′`` (eq. 15), angles wrapped.

    Parameters
    ----------
    q, q_prior : ndarray, shape (n, 6)
        Commanded CC parameters and the prior's estimate from the measured pose.
    angle_mask : sequence of bool, length 6
        Which columns are angles on a circle.

    Returns
    -------
    ndarray, shape (n, 6)
    """
    q = np.asarray(q, dtype=float)
    q_prior = np.asarray(q_prior, dtype=float)
    if q.shape != q_prior.shape or q.ndim != 2 or q.shape[1] != CC_SIZE:
        raise ValueError(f"q {q.shape} and q_prior {q_prior.shape} must both be (n, {CC_SIZE})")
    mask = _check_mask(angle_mask)
    e = q - q_prior
    e[:, mask] = wrap_angle(e[:, mask])
    return e


class InverseNet(nn.Module):
    """MLP pose → CC parameters (or residual), with its normalisation as buffers.

    ``forward`` takes and returns physical units: ``out = mlp((x − μ_in)/σ_in)·σ_out + μ_out``;
    :meth:`normalised` is the raw MLP on normalised tensors, which the loss uses.

    Parameters
    ----------
    hidden : sequence of int
        Hidden layer widths (paper: 256, 512, 512, 256).
    n_in, n_out : int
        Input (pose) and output (CC) sizes, 6 and 6.
    """

    def __init__(self, hidden: Sequence[int], n_in: int = POSE_SIZE, n_out: int = CC_SIZE):
        super().__init__()
        widths = [int(n_in), *(int(h) for h in hidden), int(n_out)]
        if any(w <= 0 for w in widths) or len(widths) < 2:
            raise ValueError(f"layer widths must be positive integers, got {widths}")
        layers: list[nn.Module] = []
        for i, (a, b) in enumerate(itertools.pairwise(widths)):
            layers.append(nn.Linear(a, b))
            if i < len(widths) - 2:
                layers.append(nn.ReLU())
        self.mlp = nn.Sequential(*layers)
        self.hidden = tuple(widths[1:-1])
        self.register_buffer("in_mean", torch.zeros(n_in, dtype=torch.float64))
        self.register_buffer("in_std", torch.ones(n_in, dtype=torch.float64))
        self.register_buffer("out_mean", torch.zeros(n_out, dtype=torch.float64))
        self.register_buffer("out_std", torch.ones(n_out, dtype=torch.float64))

    def set_normalisation(self, inputs: np.ndarray, targets: np.ndarray) -> None:
        """Per-column mean and std of inputs (n, 6) and targets (n, 6); std floored at 1e-9."""
        for name, data in (("in", inputs), ("out", targets)):
            data = np.asarray(data, dtype=float)
            mean = torch.as_tensor(data.mean(axis=0), dtype=torch.float64)
            std = torch.as_tensor(np.maximum(data.std(axis=0), 1e-9), dtype=torch.float64)
            getattr(self, f"{name}_mean").copy_(mean)
            getattr(self, f"{name}_std").copy_(std)

    def normalise_inputs(self, poses: torch.Tensor) -> torch.Tensor:
        return ((poses.double() - self.in_mean) / self.in_std).float()

    def normalise_targets(self, targets: torch.Tensor) -> torch.Tensor:
        return ((targets.double() - self.out_mean) / self.out_std).float()

    def normalised(self, x: torch.Tensor) -> torch.Tensor:
        """The MLP on normalised inputs, shape (n, n_in) → (n, n_out), float32."""
        return self.mlp(x)

    def forward(self, poses: torch.Tensor) -> torch.Tensor:
        """Physical-unit prediction, shape (n, n_in) → (n, n_out), float64."""
        return self.mlp(self.normalise_inputs(poses)).double() * self.out_std + self.out_mean

    def predict(self, poses: np.ndarray) -> np.ndarray:
        """Numpy convenience: poses (n, 6) m/rad → outputs (n, 6), no gradient."""
        poses = np.asarray(poses, dtype=float)
        if poses.ndim != 2 or poses.shape[1] != self.in_mean.shape[0]:
            n_in = self.in_mean.shape[0]
            raise ValueError(f"poses must have shape (n, {n_in}), got {poses.shape}")
        was_training = self.training
        self.eval()
        with torch.no_grad():
            out = self(torch.as_tensor(poses, dtype=torch.float64)).numpy()
        self.train(was_training)
        return out


PriorFn = Callable[[np.ndarray], np.ndarray]


@dataclass(frozen=True)
class CCPrior:
    """A CC-model inverse ``f_cc⁻¹``: pose (n, 6) → CC parameters (n, 6).

    Attributes
    ----------
    kind : str
        ``"fixed"`` (paper eq. 17: one pseudo-inverse step at a fixed reference) or ``"ik"``
        (full iterative CC inverse kinematics).
    solve : callable
        The numpy function doing it, ``(n, 6) → (n, 6)``.
    """

    kind: str
    solve: PriorFn

    def __post_init__(self) -> None:
        if self.kind not in PRIOR_KINDS:
            raise ValueError(f"prior kind must be one of {PRIOR_KINDS}, got {self.kind!r}")

    def __call__(self, poses: np.ndarray) -> np.ndarray:
        return np.asarray(self.solve(np.asarray(poses, dtype=float)), dtype=float)


PRIOR_KINDS = ("fixed", "ik")


class InverseModel:
    """A trained inverse model: pure NN (``prior`` None) or hybrid CC + NN (eq. 16).

    Parameters
    ----------
    net : InverseNet
        Trained network (predicts ``u`` for the pure model, the residual ``e`` for the hybrid).
    prior : CCPrior or None
        The CC prior of the hybrid; None for the pure NN.
    angle_mask : sequence of bool, length 6
        Which CC columns are angles (wrapped to (−π, π] in the output).
    """

    def __init__(self, net: InverseNet, prior: CCPrior | None, angle_mask: Sequence[bool]):
        self.net = net
        self.prior = prior
        self.angle_mask = _check_mask(angle_mask)

    @property
    def name(self) -> str:
        return "pure_nn" if self.prior is None else f"hybrid_{self.prior.kind}"

    def __call__(self, poses: np.ndarray) -> np.ndarray:
        """CC parameters for target poses.

        Parameters
        ----------
        poses : ndarray, shape (n, 6)
            Target tip poses (x, y, z, yaw, pitch, roll), base frame, m and rad.

        Returns
        -------
        ndarray, shape (n, 6)
            Predicted CC parameters, angles wrapped.
        """
        q = self.net.predict(poses)
        if self.prior is not None:
            q = q + self.prior(poses)
        q[:, self.angle_mask] = wrap_angle(q[:, self.angle_mask])
        return q
