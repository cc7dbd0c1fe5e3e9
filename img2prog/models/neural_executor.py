"""The neural program executor: one block (3 steps of token + arguments) -> voxels.

A differentiable stand-in for the symbolic executor, used by guided adaptation to
backpropagate a voxel loss into the generator's soft tokens and unrounded arguments.

Architecture (the reference's, sized for CPUs): the token of each step is embedded as
``probs @ E`` (so soft one-hots work as well as IDs), the arguments (divided by
``ARG_SCALE``) by a linear layer, both to ``embed``; an LSTM reads the 3 steps; its
last hidden state gives a ``code``; a linear layer maps it to a ``(C0, 4, 4, 4)``
volume that ``ConvTranspose3d`` layers (kernel 4, stride 2) double up to ``N^3``
occupancy logits.  Every decoder stage adds a learned per-position bias map, which is
what CoordConv's coordinate channels amount to after a convolution but costs one add
instead of a concatenation: it lets the decoder place parts at exact voxels.

A program is executed block by block and the blocks are merged by a voxel-wise max of
their probabilities (:meth:`NeuralExecutor.execute_program`); vacant blocks are
included and draw (almost) nothing.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import torch
from torch import nn
from torch.nn import functional as F

from img2prog.core import constants as C
from img2prog.core.errors import ShapeError
from img2prog.models.generator import ARG_SCALE


@dataclass
class NeuralExecutorConfig:
    """Architecture of :class:`NeuralExecutor`.

    ``channels`` are the decoder widths at ``4^3, 8^3, ...``: one entry per doubling,
    so ``len(channels) == log2(grid / 4)`` (3 for 32^3, 2 for 16^3).
    """

    grid: int = C.GRID_SIZE
    embed: int = 64
    hidden: int = 256
    code: int = 256
    channels: tuple[int, ...] = (64, 32, 16)
    norm: bool = True  # BatchNorm3d after the hidden deconvolutions
    pos_bias: bool = True  # a learned (C, n, n, n) bias map at every decoder stage

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "NeuralExecutorConfig":
        d = dict(d)
        d["channels"] = tuple(d["channels"])
        return cls(**d)

    def check(self) -> None:
        from img2prog.core.errors import Img2ProgError

        stages = math.log2(self.grid / 4) if self.grid >= 4 else -1
        if stages < 1 or stages != int(stages):
            raise Img2ProgError(f"grid: expected 4 * 2^s with s >= 1 (8, 16, 32, ...), got {self.grid}")
        if len(self.channels) != int(stages):
            raise Img2ProgError(f"channels: grid {self.grid} needs {int(stages)} decoder widths, "
                                f"got {len(self.channels)} ({self.channels})")
        if min(self.embed, self.hidden, self.code, *self.channels) < 1:
            raise Img2ProgError("embed, hidden, code and channels must be positive")


class NeuralExecutor(nn.Module):
    """Blocks -> occupancy logits, one ``N^3`` grid per block.

    Shapes (M = blocks, N = ``cfg.grid``):
        tokens: (M, 3) int64 statement IDs, or (M, 3, 22) float probabilities.
        args: (M, 3, 7) float arguments in voxel units (continuous, unrounded).
        returns: (M, N, N, N) occupancy logits (sigmoid > 0.5 = occupied).
    """

    def __init__(self, cfg: NeuralExecutorConfig | None = None):
        super().__init__()
        self.cfg = cfg = cfg or NeuralExecutorConfig()
        cfg.check()
        self.token_embed = nn.Parameter(torch.randn(C.VOCAB_SIZE, cfg.embed) * 0.5)
        self.arg_embed = nn.Linear(C.MAX_ARGS, cfg.embed)
        self.lstm = nn.LSTM(2 * cfg.embed, cfg.hidden, batch_first=True)
        self.to_code = nn.Sequential(nn.Linear(cfg.hidden, cfg.code), nn.ReLU(inplace=True))
        c0 = cfg.channels[0]
        self.to_volume = nn.Linear(cfg.code, c0 * 64)
        widths = list(cfg.channels) + [1]
        self.ups = nn.ModuleList()
        self.norms = nn.ModuleList()
        self.biases = nn.ParameterList()
        for i in range(len(cfg.channels)):
            self.ups.append(nn.ConvTranspose3d(widths[i], widths[i + 1], 4, 2, 1))
            last = i + 1 == len(cfg.channels)
            self.norms.append(nn.BatchNorm3d(widths[i + 1]) if cfg.norm and not last else nn.Identity())
        if cfg.pos_bias:
            for i in range(len(cfg.channels) + 1):  # the 4^3 volume and every deconvolution's output
                n = 4 * 2 ** i
                self.biases.append(nn.Parameter(torch.zeros(1, widths[i], n, n, n)))

    # -- entry checks
    @staticmethod
    def _check(tokens: torch.Tensor, args: torch.Tensor, lead: list[str]) -> None:
        from img2prog.core.check import check_shape

        S, V, A = str(C.NUM_STEPS), str(C.VOCAB_SIZE), str(C.MAX_ARGS)
        if not isinstance(tokens, torch.Tensor) or not isinstance(args, torch.Tensor):
            raise ShapeError(f"tokens, args: expected torch tensors, got {type(tokens).__name__}, "
                             f"{type(args).__name__}")
        if tokens.is_floating_point():
            check_shape(tokens, [*lead, S, V], name="tokens (probabilities)")
        elif tokens.dtype in (torch.int64, torch.int32, torch.int16, torch.int8, torch.uint8):
            check_shape(tokens, [*lead, S], name="tokens (IDs)")
            if tokens.numel() and (int(tokens.min()) < 0 or int(tokens.max()) >= C.VOCAB_SIZE):
                raise ShapeError(f"tokens (IDs): expected values in [0, {C.VOCAB_SIZE - 1}], got "
                                 f"[{int(tokens.min())}, {int(tokens.max())}]")
        else:
            raise ShapeError(f"tokens: expected int IDs or float probabilities, got dtype {tokens.dtype}")
        check_shape(args, [*lead, S, A], name="args")
        if not args.is_floating_point():
            raise ShapeError(f"args: expected a float tensor, got dtype {args.dtype}")
        if tuple(tokens.shape[:len(lead)]) != tuple(args.shape[:len(lead)]):
            raise ShapeError(f"tokens, args: expected the same leading dims, got {tuple(tokens.shape)} "
                             f"and {tuple(args.shape)}")

    # -- pieces
    def encode(self, tokens: torch.Tensor, args: torch.Tensor) -> torch.Tensor:
        """(M, 3) IDs or (M, 3, 22) probabilities, (M, 3, 7) args -> (M, code)."""
        if not tokens.is_floating_point():
            tokens = F.one_hot(tokens.long(), C.VOCAB_SIZE).to(args.dtype)
        emb = tokens.to(self.token_embed.dtype) @ self.token_embed  # (M, 3, E)
        x = torch.cat([emb, self.arg_embed(args.to(self.token_embed.dtype) / ARG_SCALE)], -1)
        _, (h, _) = self.lstm(x)
        return self.to_code(h[-1])

    def decode(self, code: torch.Tensor) -> torch.Tensor:
        """(M, code) -> (M, N, N, N) logits."""
        h = F.relu(self.to_volume(code)).view(code.shape[0], self.cfg.channels[0], 4, 4, 4)
        if self.cfg.pos_bias:
            h = h + self.biases[0].to(h.dtype)
        h = h.contiguous(memory_format=torch.channels_last_3d)
        last = len(self.ups) - 1
        for i, (up, norm) in enumerate(zip(self.ups, self.norms)):
            h = up(h)
            if self.cfg.pos_bias:
                h = h + self.biases[i + 1].to(h.dtype)
            if i < last:
                h = F.relu(norm(h))
        return h[:, 0]

    def forward(self, tokens: torch.Tensor, args: torch.Tensor) -> torch.Tensor:
        """Occupancy logits of single blocks.

        Args:
            tokens: (M, 3) int IDs or (M, 3, 22) float probabilities.
            args: (M, 3, 7) float arguments, voxel units.

        Returns:
            (M, N, N, N) logits.
        """
        self._check(tokens, args, ["M"])
        return self.decode(self.encode(tokens, args))

    def execute_program(self, tokens: torch.Tensor, args: torch.Tensor) -> torch.Tensor:
        """Occupancy probabilities of whole programs: every block drawn alone, merged by
        a voxel-wise max (vacant blocks included).  Differentiable w.r.t. soft tokens
        and arguments.

        Args:
            tokens: (B, K, 3) int IDs or (B, K, 3, 22) float probabilities.
            args: (B, K, 3, 7) float arguments, voxel units.

        Returns:
            (B, N, N, N) probabilities in [0, 1].
        """
        self._check(tokens, args, ["B", "K"])
        B, K = args.shape[:2]
        tok = tokens.reshape(B * K, *tokens.shape[2:])
        logits = self.decode(self.encode(tok, args.reshape(B * K, C.NUM_STEPS, C.MAX_ARGS)))
        N = self.cfg.grid
        return torch.sigmoid(logits.float() if logits.dtype == torch.bfloat16 else logits) \
            .view(B, K, N, N, N).amax(1)


def executor_config_dict(model: NeuralExecutor) -> dict:
    return model.cfg.to_dict()


__all__ = ["NeuralExecutorConfig", "NeuralExecutor"]
