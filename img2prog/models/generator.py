"""The program generator: a 3D ConvNet over (target, canvas), a Block LSTM and a Step LSTM.

For block k the encoder sees two channels, the target shape and the canvas the
symbolic executor drew from blocks ``0..k-1``; the Block LSTM carries what was drawn;
the Step LSTM emits the block's 3 steps, each a token over the 22 statement IDs and
an argument row for that token.  A block whose first token is vacant (ID 0) ends the
program.

Arguments are classified, not regressed: each of the 7 slots gets logits over the
integer values ``ARG_MIN..ARG_MAX`` from the step's state and the token's embedding
(the reference regressed a 22 x 7 matrix with MSE; measured here, 87% of the wrong
programs of a regressing generator had every token right and an argument off by one).
The softmax expectation of the values is the continuous argument that guided
adaptation feeds the neural executor.

Training is teacher-forced and cheap (see :func:`teacher_canvases`): every block's
canvas is computed for the whole batch in one executor pass, and all non-vacant
blocks (plus the one stop block) are encoded in one batched convolution.
"""
from __future__ import annotations

import functools
from dataclasses import asdict, dataclass

import torch
import torch.nn.functional as F
from torch import nn

from img2prog.core import constants as C
from img2prog.core.errors import ShapeError


@dataclass
class GeneratorConfig:
    """Architecture of :class:`ProgramGenerator`."""

    grid: int = C.GRID_SIZE
    channels: tuple[int, int, int] = (16, 32, 64)  # measured: 2.7x faster than (32, 64, 128) to train
    feature: int = 256
    hidden: int = 256
    embed: int = 64
    blocks: int = C.NUM_BLOCKS

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "GeneratorConfig":
        d = dict(d)
        d["channels"] = tuple(d["channels"])
        return cls(**d)


# For the gradient of a 3^3 stride-2 convolution with respect to its input, each input
# voxel's parity along an axis decides which kernel taps reach it: an even one (2m) is
# reached by tap 1 from output m, an odd one (2m + 1) by tap 2 from output m and tap 0
# from output m + 1.  _PHASE_TAPS[parity][t] is the tap that output m + t contributes
# through (-1: none).
_PHASE_TAPS = ((1, -1), (2, 0))


@functools.lru_cache(maxsize=None)
def _phase_index() -> torch.Tensor:
    """(8 parities, 8 offsets) -> the flat 3^3 kernel tap each uses, 27 where none."""
    import itertools

    idx = torch.full((8, 8), 27, dtype=torch.long)
    for p, par in enumerate(itertools.product((0, 1), repeat=3)):
        for t, off in enumerate(itertools.product((0, 1), repeat=3)):
            k = [_PHASE_TAPS[a][b] for a, b in zip(par, off)]
            if min(k) >= 0:
                idx[p, t] = (k[0] * 3 + k[1]) * 3 + k[2]
    return idx


def strided_conv3d_input_grad(grad: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """The gradient with respect to its input of ``F.conv3d(x, weight, stride=2,
    padding=1)`` (3^3 kernel, ``x`` of even sides ``2n``) for the output gradient
    ``grad`` (B, C_out, n, n, n): (B, C_in, 2n, 2n, 2n), channels_last_3d.

    Computed as one forward convolution: a 2^3 kernel over ``grad`` padded by one at the
    far end gives each input parity's sum of taps as its own group of channels, which
    are then interleaved.  It does 8/3.375 times the multiplications (a parity's absent
    taps are zeros), so only narrow layers gain (``C.PHASE_GRAD_MAX_CHANNELS``).
    """
    B, co, n = grad.shape[0], grad.shape[1], grad.shape[2]
    ci = weight.shape[1]
    taps = torch.cat([weight.flatten(2), weight.new_zeros(co, ci, 1)], 2)[:, :, _phase_index().to(weight.device)]
    v = taps.permute(2, 1, 0, 3).reshape(8 * ci, co, 2, 2, 2).contiguous(memory_format=torch.channels_last_3d)
    z = F.conv3d(F.pad(grad, (0, 1, 0, 1, 0, 1)), v)  # (B, 8 * ci, n, n, n): parity-major channels
    z = z.permute(0, 2, 3, 4, 1).reshape(B, n, n, n, 2, 2, 2, ci).permute(0, 1, 4, 2, 5, 3, 6, 7)
    return z.reshape(B, 2 * n, 2 * n, 2 * n, ci).permute(0, 4, 1, 2, 3)


class _StridedConv3d(torch.autograd.Function):
    """``F.conv3d(x, w, b, stride=2, padding=1)`` with the input gradient of
    :func:`strided_conv3d_input_grad`."""

    @staticmethod
    def forward(ctx, x, w, b):
        ctx.save_for_backward(x, w)
        ctx.bias = b is not None
        return F.conv3d(x, w, b, 2, 1)

    @staticmethod
    def backward(ctx, grad):
        x, w = ctx.saved_tensors
        gx = strided_conv3d_input_grad(grad, w) if ctx.needs_input_grad[0] else None
        gw = torch.nn.grad.conv3d_weight(x, w.shape, grad, 2, 1) if ctx.needs_input_grad[1] else None
        gb = grad.sum((0, 2, 3, 4)) if ctx.bias and ctx.needs_input_grad[2] else None
        return gx, gw, gb


def strided_conv3d(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None = None) -> torch.Tensor:
    """``F.conv3d(x, weight, bias, stride=2, padding=1)`` for a 3^3 ``weight``, the same
    function and gradients, with a faster input gradient on the CPU outside autocast:
    there oneDNN's backward-data of this convolution costs 6-10x its forward (the
    narrow generator's training step spent a fifth of its time there), and
    :func:`strided_conv3d_input_grad` 2-3x less, up to ``C.PHASE_GRAD_MAX_CHANNELS``
    input channels (measurements there).  Elsewhere (a GPU, autocast, odd sides,
    wider layers, no gradient) the plain convolution."""
    fast = (x.device.type == "cpu" and x.dtype == weight.dtype and x.dtype in (torch.float32, torch.float64)
            and torch.is_grad_enabled() and x.requires_grad and weight.shape[2:] == (3, 3, 3)
            and weight.shape[1] <= C.PHASE_GRAD_MAX_CHANNELS
            and not torch.is_autocast_enabled("cpu") and all(d % 2 == 0 for d in x.shape[2:]))
    if not fast:
        return F.conv3d(x, weight, bias, 2, 1)
    return _StridedConv3d.apply(x, weight, bias)


class StridedConv3d(nn.Conv3d):
    """``nn.Conv3d(cin, cout, 3, 2, 1)`` through :func:`strided_conv3d` (the same
    parameters and state_dict keys)."""

    def __init__(self, cin: int, cout: int):
        super().__init__(cin, cout, 3, 2, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return strided_conv3d(x, self.weight, self.bias)


class CoordConv3d(nn.Conv3d):
    """A convolution over ``(B, C, n, n, n)`` joined by 3 coordinate channels (each
    axis from -1 to 1; the last 3 input channels of the weight).  A convolution is
    linear, so the coordinates' term is the same for every sample: it is added once
    instead of concatenating ``(B, 3, n, n, n)`` (measured: the concatenation and its
    wider convolution cost a third of the encoder's head on a CPU)."""

    def __init__(self, cin: int, cout: int, kernel: int, stride: int, padding: int, *, size: int):
        super().__init__(cin + 3, cout, kernel, stride, padding)
        lin = torch.linspace(-1, 1, size)
        coords = torch.stack(torch.meshgrid(lin, lin, lin, indexing="ij"))  # (3, n, n, n)
        self.register_buffer("coords", coords[None], persistent=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        c, cl = x.shape[1], torch.channels_last_3d
        if c + 3 != self.in_channels or x.shape[2:] != self.coords.shape[2:]:
            raise ShapeError(f"CoordConv3d: expected (B, {self.in_channels - 3}, {tuple(self.coords.shape[2:])}), "
                             f"got {tuple(x.shape)}")
        w = self.weight
        main = w[:, :c].contiguous(memory_format=cl)
        if self.kernel_size == (3, 3, 3) and self.stride == (2, 2, 2) and self.padding == (1, 1, 1):
            out = strided_conv3d(x, main, self.bias)
        else:
            out = F.conv3d(x, main, self.bias, self.stride, self.padding)
        return out + F.conv3d(self.coords.to(x.dtype), w[:, c:], None, self.stride, self.padding)


class WholeConv3d(nn.Conv3d):
    """A convolution whose kernel covers its whole input, ``(B, C, k, k, k) -> (B, F,
    1, 1, 1)``, computed as the matrix product it is (measured: 3-4x faster than the
    convolution on a CPU)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.shape[1:] != (self.in_channels, *self.kernel_size):
            raise ShapeError(f"WholeConv3d: expected (B, {self.in_channels}, {tuple(self.kernel_size)}), "
                             f"got {tuple(x.shape)}")
        return F.linear(x.flatten(1), self.weight.flatten(1), self.bias)[..., None, None, None]


class VoxelEncoder(nn.Module):
    """(B, C_in, N, N, N) -> (B, F).  Strided early so 32^3 stays cheap on a CPU;
    coordinate channels join at N/2 so that positions are easy to read off."""

    def __init__(self, cin: int, channels: tuple[int, int, int], feature: int, grid: int):
        super().__init__()
        c1, c2, c3 = channels
        self.stem = nn.Sequential(nn.Conv3d(cin, c1, 4, 2, 1), nn.BatchNorm3d(c1), nn.ReLU(inplace=True))
        self.body = nn.Sequential(
            CoordConv3d(c1, c2, 3, 2, 1, size=grid // 2), nn.BatchNorm3d(c2), nn.ReLU(inplace=True),
            StridedConv3d(c2, c3), nn.BatchNorm3d(c3), nn.ReLU(inplace=True),
            WholeConv3d(c3, feature, grid // 8), nn.ReLU(inplace=True),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.head(self.stem(x))

    def head(self, h: torch.Tensor) -> torch.Tensor:
        """Stem output (B, c1, N/2, N/2, N/2) -> (B, F)."""
        return self.body(h).flatten(1)

    def stem_conv(self, x: torch.Tensor, first: int, last: int, *, bias: bool) -> torch.Tensor:
        """The stem's convolution over input channels ``first:last`` only: the stem is
        linear before its norm, so the parts over channel groups add up to the whole."""
        conv = self.stem[0]
        w = conv.weight[:, first:last].contiguous(memory_format=torch.channels_last_3d)
        return F.conv3d(x, w, conv.bias if bias else None, conv.stride, conv.padding)

    def stem_rest(self, h: torch.Tensor) -> torch.Tensor:
        """The stem after its convolution (norm, ReLU)."""
        return self.stem[2](self.stem[1](h))

    def folded(self) -> "VoxelEncoder":
        """This encoder in eval mode with each norm folded into the convolution before it:
        the same function up to rounding, with one pass over the activations fewer per
        norm (measured: the encoder 18% faster at batch 64 on a CPU).  Built again when a
        parameter or buffer changes (training, ``load_state_dict``, ``.to``)."""
        import copy

        key = tuple((t.data_ptr(), t._version) for t in (*self.parameters(), *self.buffers()))
        kept = self.__dict__.pop("_folded", None)  # (not copied into the new one)
        if kept is not None and kept[0] == key:
            self.__dict__["_folded"] = kept
            return kept[1]
        with torch.no_grad(), torch.inference_mode(False):  # kept across calls: normal tensors, even in a search
            out = copy.deepcopy(self).eval().requires_grad_(False)
            for seq in (out.stem, out.body):
                for i, norm in enumerate(seq):
                    if isinstance(norm, nn.BatchNorm3d):
                        conv = seq[i - 1]
                        scale = norm.weight.double() / (norm.running_var.double() + norm.eps).sqrt()
                        conv.weight.copy_(conv.weight.double() * scale.view(-1, 1, 1, 1, 1))
                        conv.bias.copy_((conv.bias.double() - norm.running_mean.double()) * scale + norm.bias.double())
                        seq[i] = nn.Identity()
        self.__dict__["_folded"] = (key, out)  # not a submodule: out of state_dict, .to and .train
        return out


def _inferring(fn):
    """Run a search (``fn`` returning a dict of tensors) in ``torch.inference_mode``:
    none of its many small tensors carries a version counter or autograd state
    (measured: 4-5% of ``bench infer``).  Its tensors come back as normal ones (cloned
    outside the mode), so that callers may edit them in place."""
    @functools.wraps(fn)
    def run(*args, **kwargs):
        if torch.is_inference_mode_enabled():
            return fn(*args, **kwargs)
        with torch.inference_mode():
            out = fn(*args, **kwargs)
        return {k: v.clone() for k, v in out.items()}
    return run


class ProgramGenerator(nn.Module):
    """Shapes -> programs in block form.

    Shapes: target ``(B, 1, N, N, N)`` float; canvases ``(B, K, 1, N, N, N)`` (bool or float); blocks
    ``(B, K, 3, 8)`` (teacher tokens and arguments).
    """

    def __init__(self, cfg: GeneratorConfig | None = None):
        super().__init__()
        self.cfg = cfg = cfg or GeneratorConfig()
        self.encoder = VoxelEncoder(2, cfg.channels, cfg.feature, cfg.grid)
        self.block_lstm = nn.LSTMCell(cfg.feature, cfg.hidden)
        self.token_embed = nn.Embedding(C.VOCAB_SIZE + 1, cfg.embed)  # + a start token
        self.arg_embed = nn.Linear(C.MAX_ARGS, cfg.embed)
        self.step_lstm = nn.LSTMCell(cfg.hidden + 2 * cfg.embed, cfg.hidden)
        self.token_head = nn.Linear(cfg.hidden, C.VOCAB_SIZE)
        self.arg_classifier = nn.Sequential(
            nn.Linear(cfg.hidden + cfg.embed, cfg.hidden), nn.ReLU(inplace=True),
            nn.Linear(cfg.hidden, C.MAX_ARGS * C.ARG_BINS))

    # -- pieces
    def encode(self, target: torch.Tensor, canvas: torch.Tensor) -> torch.Tensor:
        """(M, 1, N^3) target and canvas -> (M, F)."""
        x = torch.cat([target, canvas], 1)
        return self.encoder(x.contiguous(memory_format=torch.channels_last_3d))

    def step_logits(self, ctx: torch.Tensor, prev_tok: torch.Tensor, prev_args: torch.Tensor, state):
        """One Step-LSTM step for M blocks: -> (token logits (M, 22), state)."""
        inp = torch.cat([ctx, self.token_embed(prev_tok), self.arg_embed(prev_args / ARG_SCALE)], -1)
        h, c = self.step_lstm(inp, state)
        return self.token_head(h), (h, c)

    def arg_logits(self, h: torch.Tensor, tok: torch.Tensor) -> torch.Tensor:
        """(M, H) step state and (M,) token -> (M, 7, ARG_BINS) argument logits."""
        x = torch.cat([h, self.token_embed(tok)], -1)
        return self.arg_classifier(x).view(-1, C.MAX_ARGS, C.ARG_BINS)

    # -- teacher-forced training pass
    def forward(self, target: torch.Tensor, canvases: torch.Tensor, blocks: torch.Tensor,
                live: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Teacher-forced token logits ``(B, K, 3, 22)`` and argument logits
        ``(B, K, 3, 7, ARG_BINS)`` (for the teacher's token).  Only blocks where ``live``
        (B, K) is set are encoded."""
        B, K = blocks.shape[:2]
        feats = target.new_zeros(B, K, self.cfg.feature, dtype=torch.float32)
        b, k = live.nonzero(as_tuple=True)
        # as in `infer`: the target's half of the first convolution once per shape, not
        # per block; the same sums as `encode` (`img2prog bench train-generator`, one
        # AVX2 thread: 0.83-0.88 s/step, 0.90-0.99 with the channels concatenated)
        cl = torch.channels_last_3d
        target_stem = self.encoder.stem_conv(target.contiguous(memory_format=cl), 0, 1, bias=True)
        part = self.encoder.stem_conv(canvases[b, k].to(target.dtype).contiguous(memory_format=cl), 1, 2, bias=False)
        enc = self.encoder.head(self.encoder.stem_rest(part + target_stem[b]))
        feats = feats.index_put((b, k), enc.float())
        h = feats.new_zeros(B, self.cfg.hidden)
        c = torch.zeros_like(h)
        ctx = []
        for j in range(K):
            h, c = self.block_lstm(feats[:, j], (h, c))
            ctx.append(h)
        ctx = torch.stack(ctx, 1)  # (B, K, H)
        M = B * K
        ctx = ctx.reshape(M, -1)
        tok = blocks[..., 0].reshape(M, C.NUM_STEPS)
        args = blocks[..., 1:].reshape(M, C.NUM_STEPS, C.MAX_ARGS).float()
        prev_tok = torch.full((M,), C.VOCAB_SIZE, dtype=torch.long, device=blocks.device)
        prev_args = args.new_zeros(M, C.MAX_ARGS)
        state = None
        out_logits, out_args = [], []
        for s in range(C.NUM_STEPS):
            logits, state = self.step_logits(ctx, prev_tok, prev_args, state)
            out_logits.append(logits)
            out_args.append(self.arg_logits(state[0], tok[:, s]))
            prev_tok, prev_args = tok[:, s], args[:, s]
        logits = torch.stack(out_logits, 1).view(B, K, C.NUM_STEPS, C.VOCAB_SIZE)
        arg_logits = torch.stack(out_args, 1).view(B, K, C.NUM_STEPS, C.MAX_ARGS, C.ARG_BINS)
        return logits, arg_logits

    # -- inference
    @_inferring
    def infer(self, target: torch.Tensor, **search) -> dict[str, torch.Tensor]:
        """Greedy decoding with the symbolic executor drawing the canvas, and the search
        around it: :func:`img2prog.search.decoding.decode` with these options
        (``refine``, ``polish``, ``retry``, ``settle``, ``soft``, ...).  (B, 1, N, N, N)
        float -> ``{"blocks": (B, K, 3, 8) int64}`` (and with ``soft`` the token
        probabilities and expected arguments)."""
        from img2prog.search.decoding import decode

        return decode(self, target, **search)


class GeneratorPair(nn.Module):
    """Two generators trained apart, inferring as one.

    With the full search (``retry`` and ``polish``), the shapes the first generator's
    search leaves not drawn exactly, or drawn exactly only by a program no template
    would write (:func:`img2prog.search.prior_check.exact_share` 0), are inferred again by the second with the
    same search; its program replaces the first's where it draws the shape better, or
    as exactly and plausibly where the first's was not.  Why: generators trained apart
    misread different shapes (of the shipped generator's wrong programs on two
    held-out streams, a second trained from scratch for 9,500 steps writes 14 of 21
    exactly), while the search cannot leave a reading the network got wrong from the
    start.  Other searches, and ``soft`` or the internal options (``force``,
    ``extend``, ``refine_rows``), are the first's alone, so that figures of the
    network alone or of a partial search stay its own.

    Shapes: as :meth:`ProgramGenerator.infer`.
    """

    def __init__(self, first: ProgramGenerator, second: ProgramGenerator):
        super().__init__()
        if first.cfg.grid != second.cfg.grid:
            raise ShapeError(f"GeneratorPair: expected generators of one grid, got {first.cfg.grid} and "
                             f"{second.cfg.grid}")
        self.first, self.second = first, second

    @property
    def cfg(self) -> GeneratorConfig:
        return self.first.cfg

    @_inferring
    def infer(self, target: torch.Tensor, **search) -> dict[str, torch.Tensor]:
        """:meth:`ProgramGenerator.infer` of the first, the second's where it does better
        (:func:`img2prog.search.decoding.infer_pair`)."""
        from img2prog.search.decoding import infer_pair

        return infer_pair(self, target, **search)


def model_spec(model) -> tuple:
    """What rebuilds ``model`` (a :class:`ProgramGenerator` or a :class:`GeneratorPair`)
    elsewhere, its weights aside (:func:`from_spec`; worker processes)."""
    if isinstance(model, GeneratorPair):
        return ("pair", model.first.cfg, model.second.cfg)
    return ("one", model.cfg)


def from_spec(spec: tuple):
    """The untrained model of a :func:`model_spec`."""
    if spec[0] == "pair":
        return GeneratorPair(ProgramGenerator(spec[1]), ProgramGenerator(spec[2]))
    return ProgramGenerator(spec[1])


ARG_SCALE = 8.0
"""Arguments enter the networks divided by this (values span about +-16)."""


def expected_args(arg_logits: torch.Tensor) -> torch.Tensor:
    """(..., ARG_BINS) argument logits -> (...) expected value (differentiable)."""
    values = torch.arange(C.ARG_MIN, C.ARG_MAX + 1, device=arg_logits.device, dtype=arg_logits.dtype)
    return arg_logits.softmax(-1) @ values


def arg_classes(args: torch.Tensor) -> torch.Tensor:
    """Integer argument values -> their class indices (clamped into ``ARG_MIN..ARG_MAX``)."""
    return (args.long() - C.ARG_MIN).clamp(0, C.ARG_BINS - 1)

def live_blocks(blocks: torch.Tensor) -> torch.Tensor:
    """(B, K, 3, 8) -> (B, K) bool: the non-vacant blocks and the first vacant one (the stop)."""
    vac = blocks[..., 0, 0] == C.ID_VACANT
    seen = torch.cumsum(vac.long(), 1)
    return (seen == 0) | ((seen == 1) & vac)


def teacher_canvases(blocks: torch.Tensor, *, size: int = C.GRID_SIZE) -> tuple[torch.Tensor, torch.Tensor]:
    """Canvases for teacher forcing, in one executor pass.

    Args:
        blocks: (B, K, 3, 8) ground-truth blocks.

    Returns:
        ``canvases`` (B, K, N, N, N) bool, canvas k = what blocks ``0..k-1`` draw, and
        ``live`` (B, K) bool: the non-vacant blocks plus the first vacant one (the stop).
    """
    from img2prog.executor.symbolic import execute

    B, K = blocks.shape[:2]
    live = live_blocks(blocks)
    each = execute(blocks.reshape(B * K, 1, C.NUM_STEPS, C.ROW_WIDTH), size=size)  # block j alone
    each = each.view(B, K, size, size, size)
    canv = torch.zeros_like(each)
    for j in range(1, K):  # a running OR: (far) faster than cummax on CPU
        canv[:, j] = canv[:, j - 1] | each[:, j - 1]
    return canv, live


def config_dict(model: ProgramGenerator) -> dict:
    return model.cfg.to_dict()
