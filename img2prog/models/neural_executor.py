"""The neural program executor: one block (3 steps of token + arguments) -> voxels.

A differentiable stand-in for the symbolic executor, used by guided adaptation to
backpropagate a voxel loss into the generator's soft tokens and unrounded arguments.

Architecture.  The reference's core, sized for CPUs: the token of each step is
embedded as ``probs @ E`` (so soft one-hots work as well as IDs), the arguments
(divided by ``ARG_SCALE``) by a linear layer, both to ``embed``; an LSTM reads the 3
steps; its last hidden state gives a ``code``; a linear layer maps it to a
``(C0, 4, 4, 4)`` volume that ``ConvTranspose3d`` layers (kernel 4, stride 2) double
up to ``N/2``; the last doubling is a sub-pixel convolution (``Conv3d`` with kernel 3
to 8 phases, shuffled into ``N^3`` logits), a superset of a stride-2 transposed
convolution that runs about 4x faster on CPUs than a ``ConvTranspose3d`` to one channel
(measured: 25 ms vs 98 ms forward at batch 64, bf16, one core).  Every decoder stage
adds a learned per-position bias map (what CoordConv's coordinate channels amount to
after a convolution, for one add).

On top, for precision at a CPU budget (a plain code -> deconvolution decoder reached
only IoU 0.66 single / 0.33 compound after 96k training blocks here):

* :class:`Anchors`: positions on each axis as token-conditioned *linear* maps of the
  raw arguments (``theta = sum_s (p_s @ W_s) . args_s + p_s @ b_s``).  Every bound the
  symbolic executor uses is such a combination (``h``, ``h + t``, ``c - r``,
  ``s + k * d``), so a position is exact instead of having to be squeezed through the
  code; soft steps ``sigmoid(kappa (x - theta))`` turn them into features of the voxel
  coordinates, smooth in the arguments (guided adaptation backpropagates through them).
  Disc anchors (centre and radius in the (a1, a2) plane) do the same for discs.
* :class:`FactorHead`: terms ``T_r = a_r(x_r) + B_r(x_s, x_t)``, a 1-D profile along
  axis r plus a 2-D map over the other two, small MLPs over (code, anchor features,
  position) evaluated on N and N^2 points only.  A sum of two logits is positive only
  where both are (an AND), so one term draws a box, an axis-aligned grid or stack of
  boxes, a disc or a cross of arms (r = 0), or a tilted back (r = 2) -- nearly every
  template block.  The terms are merged by a soft OR (logsumexp) and the
  deconvolutions add a residual (zero at initialisation) for what no term draws (free
  segments, rotated lines).  (An earlier soft OR of terms *and* deconvolutions let
  the terms die: pushed far below the deconvolutions, they got no gradient.)

Loops (``unroll``, the default).  A block's For loop is unrolled before drawing: every
copy becomes a single statement (the translation offsets added to the body's first
three arguments, a rotated cross arm's direction stepped, a rotated segment's end point
turned), the network draws each copy, and the copies are merged by a voxel-wise max of
their logits.  So one network learns single statements only, and a loop of four legs is
as exact as one leg (learned end to end, loops reached IoU 0.80 against 0.95 for single
statements).  Which loop a block is comes from the argmax of its step tokens and the
counts are rounded (both discrete); the arguments, offsets and end points stay
differentiable (rotated end points are rounded with a straight-through gradient).

A program is executed block by block and the blocks are merged by a voxel-wise max of
their probabilities (:meth:`NeuralExecutor.execute_program`); vacant blocks are
included and draw (almost) nothing.  Use the model in ``eval()`` mode there (BatchNorm).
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
    factor_head: bool = True  # the three "1-D profile + 2-D map" terms (FactorHead)
    factor_hidden: int = 32
    anchors: int = 16  # positions per axis (Anchors)
    disc_anchors: int = 4  # discs in the (a1, a2) plane
    factor_axes: tuple[int, ...] = (0, 2)  # the profile axis of each term (0: boxes, discs; 2: tilted backs)
    unroll: bool = True  # loops unrolled into single statements before drawing

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "NeuralExecutorConfig":
        d = dict(d)
        d["channels"] = tuple(d["channels"])
        if "factor_axes" in d:
            d["factor_axes"] = tuple(d["factor_axes"])
        d.setdefault("unroll", False)  # checkpoints from before unrolling drew loops whole
        return cls(**d)

    def check(self) -> None:
        from img2prog.core.errors import Img2ProgError

        stages = math.log2(self.grid / 4) if self.grid >= 4 else -1
        if stages < 1 or stages != int(stages):
            raise Img2ProgError(f"grid: expected 4 * 2^s with s >= 1 (8, 16, 32, ...), got {self.grid}")
        if len(self.channels) != int(stages):
            raise Img2ProgError(f"channels: grid {self.grid} needs {int(stages)} decoder widths, "
                                f"got {len(self.channels)} ({self.channels})")
        if min(self.embed, self.hidden, self.code, self.factor_hidden, self.anchors, *self.channels) < 1 \
                or self.disc_anchors < 0:
            raise Img2ProgError("embed, hidden, code, factor_hidden, anchors and channels must be positive")


def voxel_centres(grid: int) -> torch.Tensor:
    """(N,) voxel centres in program units (offsets from the centre on the 32^3 grid):
    on 32^3, voxel i has centre ``i + 0.5 - 16``."""
    return (torch.arange(grid, dtype=torch.float32) + 0.5) * (C.GRID_SIZE / grid) - C.CENTER


class Anchors(nn.Module):
    """Token-conditioned linear maps of the raw arguments.

    ``theta[k] = sum_s sum_j (p_s @ W[s])[k, j] * args_s[j] + (p_s @ b[s])[k]`` for
    ``3 * anchors`` axis positions and ``disc_anchors`` discs (centre a1, centre a2,
    radius), all in program units.
    """

    W_SCALE, B_SCALE = 8.0, 32.0
    """The maps are stored divided by these, so that Adam (whose steps are about ``lr`` in
    parameter units) moves positions by voxels, not hundredths of one, per 1000 steps."""

    def __init__(self, anchors: int, discs: int):
        super().__init__()
        self.ka, self.kd = anchors, discs
        out = 3 * anchors + 3 * discs
        self.W = nn.Parameter(torch.randn(C.NUM_STEPS, C.VOCAB_SIZE, out, C.MAX_ARGS) * (0.15 / self.W_SCALE))
        self.b = nn.Parameter(torch.randn(C.NUM_STEPS, C.VOCAB_SIZE, out) * (3.0 / self.B_SCALE))

    def forward(self, probs: torch.Tensor, args: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(M, 3, 22) probabilities, (M, 3, 7) args -> axis positions (M, 3, anchors) and
        discs (M, discs, 3)."""
        W, b = self.W.to(probs.dtype) * self.W_SCALE, self.b.to(probs.dtype) * self.B_SCALE
        mix = torch.einsum("mst,stkj->mskj", probs, W)  # (M, 3, K, 7)
        theta = torch.einsum("mskj,msj->mk", mix, args) + torch.einsum("mst,stk->mk", probs, b)
        M = theta.shape[0]
        axis = theta[:, : 3 * self.ka].view(M, 3, self.ka)
        disc = theta[:, 3 * self.ka:].view(M, self.kd, 3)
        return axis, disc


class FactorHead(nn.Module):
    """Occupancy terms ``T_r = a_r(x_r) + B_r(x_s, x_t)`` for the axes r in ``axes``, merged
    by a soft OR (logsumexp): (M, code) -> (M, N, N, N) logits.

    ``a_r`` is an MLP over (code, anchor steps on axis r, Fourier position); ``B_r`` an
    MLP over (code, anchor steps on axes s and t, positions, and for r = 0 the disc
    features), each evaluated on N or N^2 points only.
    """

    KAPPA_SCALE = 4.0

    def __init__(self, code: int, grid: int, hidden: int, anchors: int, discs: int, axes=(0, 2),
                 freqs=(1, 2, 4, 8)):
        super().__init__()
        x = voxel_centres(grid) / C.CENTER  # in (-1, 1)
        pe = [x] + [f(math.pi * k * x) for k in freqs for f in (torch.sin, torch.cos)]
        self.register_buffer("pe", torch.stack(pe, -1), persistent=False)  # (N, P)
        self.register_buffer("x", voxel_centres(grid), persistent=False)  # (N,) program units
        P, H, K, R = self.pe.shape[1], hidden, anchors, len(axes)
        self.H, self.kd, self.axes = H, discs, tuple(axes)
        self.planes = [tuple(a for a in range(3) if a != r) for r in self.axes]
        # step sharpness kappa = exp(KAPPA_SCALE * param), likewise scaled for Adam
        self.log_kappa = nn.Parameter(torch.full((3, K), math.log(5.0) / self.KAPPA_SCALE))
        self.log_kappa_disc = nn.Parameter(torch.full((max(discs, 1),), math.log(5.0) / self.KAPPA_SCALE))

        def table(*shape):
            return nn.Parameter(torch.randn(*shape) / math.sqrt(shape[-2]))

        # 1-D profiles a_r: two hidden layers
        self.line_code = nn.Linear(code, R * H)
        self.line_pos = table(R, P, H)
        self.line_anchor = table(R, K, H)
        self.line_mid = table(R, H, H)
        self.line_code2 = nn.Linear(code, R * H)
        self.line_out = nn.Parameter(torch.randn(R, H) / math.sqrt(H))
        self.line_bias = nn.Parameter(torch.zeros(R))
        # 2-D maps B_r over (s, t)
        self.plane_code = nn.Linear(code, R * H)
        self.plane_pos = table(2 * R, P, H)  # [r] for axis s, [R + r] for axis t
        self.plane_anchor = table(2 * R, K, H)
        self.plane_disc = table(max(discs, 1), H)
        self.plane_mid = table(R, H, H)
        self.plane_code2 = nn.Linear(code, R * H)
        self.plane_out = nn.Parameter(torch.randn(R, H) / math.sqrt(H))
        self.plane_bias = nn.Parameter(torch.full((R,), -2.0))

    def forward(self, code: torch.Tensor, axis: torch.Tensor, disc: torch.Tensor) -> torch.Tensor:
        M, H, R = code.shape[0], self.H, len(self.axes)
        dt = code.dtype
        pe = self.pe.to(dt)
        N = pe.shape[0]
        # the soft steps at full precision (float32 or better), then in the compute dtype
        pd = torch.promote_types(axis.dtype, torch.float32)
        xp, axis, disc = self.x.to(pd), axis.to(pd), disc.to(pd)
        with torch.autocast(code.device.type, enabled=False):
            kappa = (self.log_kappa.to(pd) * self.KAPPA_SCALE).exp()
            steps = torch.sigmoid(kappa[None, :, None, :] * (xp[None, None, :, None] - axis[:, :, None, :]))
            if self.kd and 0 in self.axes:
                d2 = (xp[None, None, :, None] - disc[:, :, None, None, 0]) ** 2 \
                    + (xp[None, None, None, :] - disc[:, :, None, None, 1]) ** 2  # (M, D, N, N)
                kd = (self.log_kappa_disc.to(pd) * self.KAPPA_SCALE).exp()[None, :, None, None]
                inside = torch.sigmoid(kd * (disc[:, :, None, None, 2].abs() - torch.sqrt(d2 + 0.25)))
        steps = steps.to(dt)  # (M, 3, N, K)
        # profiles a_r(x_r): (M, R, N)
        h = (self.line_code(code).view(M, R, 1, H) + torch.einsum("np,rph->rnh", pe, self.line_pos.to(dt))[None]
             + torch.einsum("mrnk,rkh->mrnh", steps[:, list(self.axes)], self.line_anchor.to(dt)))
        h = F.relu(torch.einsum("mrnh,rhk->mrnk", F.relu(h), self.line_mid.to(dt))
                   + self.line_code2(code).view(M, R, 1, H))
        a = torch.einsum("mrnh,rh->mrn", h, self.line_out.to(dt)) + self.line_bias.to(dt)[:, None]
        # maps B_r(x_s, x_t): (M, R, N, N)
        pos = torch.einsum("np,rph->rnh", pe, self.plane_pos.to(dt))  # (2R, N, H)
        s_ax = [s for s, _ in self.planes]
        t_ax = [t for _, t in self.planes]
        fs = torch.einsum("mrnk,rkh->mrnh", steps[:, s_ax], self.plane_anchor[:R].to(dt)) + pos[None, :R]
        ft = torch.einsum("mrnk,rkh->mrnh", steps[:, t_ax], self.plane_anchor[R:].to(dt)) + pos[None, R:]
        g = self.plane_code(code).view(M, R, 1, 1, H) + fs[:, :, :, None] + ft[:, :, None, :]  # (M, R, N, N, H)
        if self.kd and 0 in self.axes:  # discs lie in the (a1, a2) plane: the map of term r = 0
            r0 = self.axes.index(0)
            dfeat = torch.einsum("mdst,dh->msth", inside.to(dt), self.plane_disc.to(dt))[:, None]
            if R > 1:
                parts = [dfeat.new_zeros(M, 1, N, N, H)] * R
                parts[r0] = dfeat
                dfeat = torch.cat(parts, 1)
            g = g + dfeat
        g = F.relu(torch.einsum("mrsth,rhk->mrstk", F.relu(g), self.plane_mid.to(dt))
                   + self.plane_code2(code).view(M, R, 1, 1, H))
        b = torch.einsum("mrsth,rh->mrst", g, self.plane_out.to(dt)) + self.plane_bias.to(dt)[:, None, None]
        a, b = a.to(pd), b.to(pd)  # the N^3 merge in float32 (or better)
        view = {0: (slice(None), None, None), 1: (None, slice(None), None), 2: (None, None, slice(None))}
        terms = []
        for i, r in enumerate(self.axes):
            # a_r along axis r, B_r over (s, t) broadcast along r
            terms.append(a[:, i][(slice(None), *view[r])] + b[:, i].unsqueeze(1 + r))
        if len(terms) == 1:
            return terms[0]
        if len(terms) == 2:  # logsumexp(x, y) = y + softplus(x - y): fewer passes over N^3
            return terms[1] + F.softplus(terms[0] - terms[1])
        return torch.stack(terms, 1).logsumexp(1)


class NeuralExecutor(nn.Module):
    """Blocks -> occupancy logits, one ``N^3`` grid per block.

    Shapes (M = blocks, N = ``cfg.grid``):
        tokens: (M, 3) int64 statement IDs, or (M, 3, 22) float probabilities.
        args: (M, 3, 7) float arguments in voxel units (continuous, unrounded).
        returns: (M, N, N, N) occupancy logits (sigmoid > 0.5 = occupied).

    Example:
        >>> cfg = NeuralExecutorConfig(grid=16, embed=8, hidden=16, code=16, channels=(8, 4))
        >>> net = NeuralExecutor(cfg).eval()
        >>> net(torch.zeros(2, 3, dtype=torch.long), torch.zeros(2, 3, 7)).shape
        torch.Size([2, 16, 16, 16])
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
            last = i + 1 == len(cfg.channels)
            if last:  # sub-pixel: 8 phases at N/2, shuffled to N
                self.ups.append(nn.Conv3d(widths[i], 8, 3, 1, 1))
            else:
                self.ups.append(nn.ConvTranspose3d(widths[i], widths[i + 1], 4, 2, 1))
            self.norms.append(nn.BatchNorm3d(widths[i + 1]) if cfg.norm and not last else nn.Identity())
        if cfg.pos_bias:
            for i in range(len(cfg.channels) + 1):  # the 4^3 volume and every stage's output
                n = 4 * 2 ** i
                self.biases.append(nn.Parameter(torch.zeros(1, widths[i], n, n, n)))
        self.ups.to(memory_format=torch.channels_last_3d)  # (the rest holds 4-d tables: not model-wide)
        if cfg.factor_head:
            self.anchor_map = Anchors(cfg.anchors, cfg.disc_anchors)
            self.factor = FactorHead(cfg.code, cfg.grid, cfg.factor_hidden, cfg.anchors, cfg.disc_anchors,
                                     axes=cfg.factor_axes)
            nn.init.zeros_(self.ups[-1].weight)  # the deconvolutions start as a zero residual
            nn.init.zeros_(self.ups[-1].bias)
        else:
            self.anchor_map, self.factor = None, None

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
    def _probs(self, tokens: torch.Tensor, args: torch.Tensor) -> torch.Tensor:
        if not tokens.is_floating_point():
            return F.one_hot(tokens.long(), C.VOCAB_SIZE).to(args.dtype)
        return tokens.to(args.dtype)

    def encode(self, probs: torch.Tensor, args: torch.Tensor) -> torch.Tensor:
        """(M, 3, 22) probabilities, (M, 3, 7) args -> (M, code)."""
        emb = probs @ self.token_embed.to(probs.dtype)  # (M, 3, E)
        x = torch.cat([emb, self.arg_embed(args / ARG_SCALE)], -1)
        _, (h, _) = self.lstm(x)
        return self.to_code(h[-1])

    def decode(self, code: torch.Tensor) -> torch.Tensor:
        """(M, code) -> (M, N, N, N) logits of the deconvolutions alone."""
        h = F.relu(self.to_volume(code)).view(code.shape[0], self.cfg.channels[0], 4, 4, 4)
        if self.cfg.pos_bias:
            h = h + self.biases[0].to(h.dtype)
        h = h.contiguous(memory_format=torch.channels_last_3d)
        last = len(self.ups) - 1
        for i, (up, norm) in enumerate(zip(self.ups, self.norms)):
            h = up(h)
            if i == last:
                h = _voxel_shuffle(h)
            if self.cfg.pos_bias:
                h = h + self.biases[i + 1].to(h.dtype)
            if i < last:
                h = F.relu(norm(h))
        return h[:, 0]

    def _logits(self, tokens: torch.Tensor, args: torch.Tensor) -> torch.Tensor:
        probs = self._probs(tokens, args)
        if not self.cfg.unroll:
            return self._draw(probs, args)
        cp, ca, owner = unroll_inputs(probs, args)
        M, R = probs.shape[0], cp.shape[0]
        idle = F.one_hot(torch.zeros(R, 2, dtype=torch.long, device=cp.device), C.VOCAB_SIZE).to(cp.dtype)
        out = self._draw(torch.cat([cp[:, None], idle], 1), torch.cat([ca[:, None], ca.new_zeros(R, 2, C.MAX_ARGS)], 1))
        if R == M:  # no loops: one copy per block, in block order
            return out
        flat = out.flatten(1)
        merged = flat.new_zeros(M, flat.shape[1]).scatter_reduce(0, owner[:, None].expand_as(flat), flat, "amax",
                                                                 include_self=False)
        return merged.view(M, *out.shape[1:])

    def _draw(self, probs: torch.Tensor, args: torch.Tensor) -> torch.Tensor:
        code = self.encode(probs, args)
        out = self.decode(code)
        if self.factor is not None:  # the terms' soft OR, plus the deconvolutions as a residual
            # positions in float32 (or better): bf16 would round a bound of 16 by up to 0.06 voxel
            pd = torch.promote_types(args.dtype, torch.float32)
            with torch.autocast(args.device.type, enabled=False):
                axis, disc = self.anchor_map(probs.to(pd), args.to(pd))
            out = self.factor(code, axis, disc) + out.to(pd)
        return out

    def forward(self, tokens: torch.Tensor, args: torch.Tensor) -> torch.Tensor:
        """Occupancy logits of single blocks.

        Args:
            tokens: (M, 3) int IDs or (M, 3, 22) float probabilities.
            args: (M, 3, 7) float arguments, voxel units.

        Returns:
            (M, N, N, N) logits.
        """
        self._check(tokens, args, ["M"])
        return self._logits(tokens, args)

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
        logits = self._logits(tok, args.reshape(B * K, C.NUM_STEPS, C.MAX_ARGS))
        N = self.cfg.grid
        if logits.dtype == torch.bfloat16:
            logits = logits.float()
        return torch.sigmoid(logits).view(B, K, N, N, N).amax(1)


def _straight_round(x: torch.Tensor) -> torch.Tensor:
    return x + (x.round() - x).detach()


def unroll_inputs(probs: torch.Tensor, args: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Unroll the loops of blocks into single statements, as the symbolic executor does.

    Args:
        probs: (M, 3, 22) step token probabilities (the block form is read off their argmax).
        args: (M, 3, 7) arguments, voxel units.

    Returns:
        ``probs`` (R, 22) and ``args`` (R, 7) of the copies and ``owner`` (R,), the block
        of each copy (block-major, every block at least one copy: a vacant or invalid
        block, or a loop run 0 times, gets one vacant statement).
    """
    from img2prog.executor.symbolic import block_kind_codes, turn

    M, dev = probs.shape[0], probs.device
    ids = probs.argmax(-1)
    kind = block_kind_codes(ids)
    times = args[:, :2, 0].detach().round().clamp(0, C.MAX_FOR_TIMES).long()  # loop counts of steps 0, 1
    inner = torch.where(kind == 3, times[:, 1], 1)
    count = torch.where(kind >= 2, times[:, 0], 1) * inner
    nothing = (kind == 0) | (count == 0)
    count = count.clamp(min=1)
    owner = torch.repeat_interleave(torch.arange(M, device=dev), count)
    R = owner.shape[0]
    q = torch.arange(R, device=dev) - (count.cumsum(0) - count).index_select(0, owner)  # copy index in its block
    # (a nested loop whose inner count rounds to 0 -- soft arguments in guided adaptation --
    # has one blank copy: divide by 1 there)
    k, inn = kind.index_select(0, owner), inner.clamp(min=1).index_select(0, owner)
    step = (k >= 2).long() + (k == 3).long()  # where the primitive sits
    cp = probs[owner, step]
    ca = args[owner, step]
    prim = ids[owner, step]
    # translations: copy (i, j) adds i * u + j * v to the first three arguments
    trans = ((k == 2) | (k == 3)).to(ca.dtype)[:, None]
    i, j = (q // inn).to(ca.dtype)[:, None], (q % inn).to(ca.dtype)[:, None]
    shift = (i * args[owner, 0, 1:4] + j * args[owner, 1, 1:4] * (k == 3).to(ca.dtype)[:, None]) * trans
    cols = [ca[:, :3] + shift, ca[:, 3:4], ca[:, 4:5], ca[:, 5:6], ca[:, 6:]]
    rot = k == 4
    qf = q.to(ca.dtype)
    # rotated cross arm: the direction steps by dk per copy, read mod 4 (around [-0.5, 3.5))
    arm = prim == C.ID_BASE_LINE
    direction = ca[:, 5] + torch.where(rot & arm, qf * args[owner, 0, 1], 0.0)
    cols[3] = torch.where(arm, torch.remainder(direction + 0.5, 4.0) - 0.5, ca[:, 5])[:, None]
    # rotated segment: the second end point turns about the vertical through the first
    seg = rot & (prim == C.ID_LINE)
    if bool(seg.any()):  # turned in float64 by the executor's own table, so that ties round alike
        cos, sin = turn(times[:, 0].index_select(0, owner).clamp(3, 6), q.clamp(max=C.MAX_FOR_TIMES))
        y1, z1 = ca[:, 1].double(), ca[:, 2].double()
        dy, dz = ca[:, 4].double() - y1, ca[:, 5].double() - z1
        y2 = (y1 + _straight_round(dy * cos - dz * sin)).to(ca.dtype)
        z2 = (z1 + _straight_round(dy * sin + dz * cos)).to(ca.dtype)
        cols[2] = torch.where(seg, y2, ca[:, 4])[:, None]
        cols[3] = torch.where(seg, z2, cols[3][:, 0])[:, None]
    ca = torch.cat(cols, 1)
    blank = nothing.index_select(0, owner)[:, None]
    vacant = F.one_hot(torch.zeros(R, dtype=torch.long, device=dev), C.VOCAB_SIZE).to(cp.dtype)
    return torch.where(blank, vacant, cp), torch.where(blank, 0.0, ca), owner


def _voxel_shuffle(x: torch.Tensor) -> torch.Tensor:
    """(M, 8, n, n, n) phases -> (M, 1, 2n, 2n, 2n); phase ``4a + 2b + c`` fills the
    voxels ``(2i + a, 2j + b, 2k + c)``."""
    M, _, n = x.shape[:3]
    x = x.reshape(M, 2, 2, 2, n, n, n).permute(0, 4, 1, 5, 2, 6, 3)  # (M, n, 2, n, 2, n, 2)
    return x.reshape(M, 1, 2 * n, 2 * n, 2 * n)


__all__ = ["Anchors", "FactorHead", "NeuralExecutor", "NeuralExecutorConfig", "unroll_inputs", "voxel_centres"]
