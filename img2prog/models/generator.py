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
from img2prog.dsl.encoding import arg_mask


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

    def _steps(self, ctx: torch.Tensor, prev_tok: torch.Tensor, prev_args: torch.Tensor, state):
        """One Step-LSTM step for M blocks: -> (token logits (M, 22), state)."""
        inp = torch.cat([ctx, self.token_embed(prev_tok), self.arg_embed(prev_args / ARG_SCALE)], -1)
        h, c = self.step_lstm(inp, state)
        return self.token_head(h), (h, c)

    def _arg_logits(self, h: torch.Tensor, tok: torch.Tensor) -> torch.Tensor:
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
            logits, state = self._steps(ctx, prev_tok, prev_args, state)
            out_logits.append(logits)
            out_args.append(self._arg_logits(state[0], tok[:, s]))
            prev_tok, prev_args = tok[:, s], args[:, s]
        logits = torch.stack(out_logits, 1).view(B, K, C.NUM_STEPS, C.VOCAB_SIZE)
        arg_logits = torch.stack(out_args, 1).view(B, K, C.NUM_STEPS, C.MAX_ARGS, C.ARG_BINS)
        return logits, arg_logits

    # -- inference
    @_inferring
    def infer(self, target: torch.Tensor, *, soft: bool = False, refine: int = 0,
              polish: int = 0, retry: int = 0, settle: bool = True, order: bool = True, refit: bool = True,
              sidestep: int = C.SIDESTEP_WIDTH, append: bool = True, force: torch.Tensor | None = None,
              extend: torch.Tensor | None = None, refine_rows: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """Greedy decoding with the symbolic executor drawing the canvas.

        Args:
            target: (B, 1, N, N, N) float occupancy.
            soft: also return the token probabilities and unrounded arguments
                (what guided adaptation feeds the neural executor).
            refine: for up to this many of each block's least certain argument slots,
                try the second-choice value and keep those that raise the IoU of the
                canvas with the target (:func:`img2prog.executor.refine.refine_blocks`);
                0 is the network alone.
            polish: then up to this many whole-program edits per shape, each kept
                when it raises the IoU with the target
                (:func:`img2prog.executor.refine.polish_programs`); ``probs`` and
                ``args`` stay the network's.
            retry: shapes still not drawn exactly with an IoU of at least
                ``C.RETRY_MIN_IOU`` are decoded again, once for each of their
                ``retry`` least certain blocks (up to the first vacant one; every
                such block, up to ``C.RETRY_ALL_BLOCKS``, for shapes drawn with an
                IoU of at least ``C.RETRY_ALL_MIN_IOU``) with that block's first
                token set to the network's second choice (a block
                missed, a block added where the program should stop, a wrong part),
                refined and polished alike; the best drawing is kept when it raises
                the IoU.  Shapes not drawn exactly whose first decoding refinement
                changed are also decoded and polished without it, at any IoU
                (``C.RETRY_UNREFINED``): refining judges a block before the later
                ones are drawn, and can grow it over their voxels.
            settle: end with the canonical form of the program, the drawing
                unchanged (:func:`img2prog.executor.refine.settle_programs`): how
                template labels write the same voxels.  With ``retry`` and
                ``polish``, a program drawing its input exactly that no template
                would write (:mod:`img2prog.data.prior`) is rewritten (a part's ID
                changed, a part cut in two, a block dropped; ``C.PRIOR_RECHECK``); of
                the exact programs templates would write, the most common replaces
                it.  With ``polish`` and ``refit``, settled programs still not
                drawing their input are searched once more (:meth:`_settled_again`).
            order: with ``settle``, the blocks sorted as labels are; ``False``:
                settled in the order decoded (``evaluate generator`` scores both:
                sorted, ``settle_programs`` of these gives what ``order=True`` does).
            refit: with ``polish``, the tilted backs and the segments of shapes
                still not drawn exactly are refitted, parts drawn once are tried
                in translation loops (:func:`img2prog.executor.refine.refit_backs`,
                :func:`img2prog.executor.refine.refit_lines`,
                :func:`img2prog.executor.refine.refit_loops`) and the programs
                polished again (a retry's decodings are not: it keeps the search
                affordable).
            sidestep: with ``polish``, shapes still not drawn exactly are polished
                again from up to this many edits each that keep their IoU
                (:func:`img2prog.executor.refine.sidestep_programs`; not in a
                retry's decodings either).
            append: with ``polish``, shapes not drawn exactly are also decoded on
                from their whole program, one more block forced to draw (see
                ``extend``), refined and polished in the same batch as the retries
                (a part the network stopped before); the best drawing is kept.  With
                ``refit`` too, shapes still not drawn exactly within
                ``C.RETRY_MIN_IOU`` are decoded on again after the refits, and
                refitted.
            force: (B, K) int64 first tokens to decode block k with (-1: the
                network's choice, -2: its best choice that is not vacant).
            extend: (B, K, 3, 8) int64 programs to go on from: their non-vacant
                leading blocks are taken as written, and the block after them is
                decoded with a first token that is not vacant (a block the program
                missed; the token ``force`` gives there, if any), the rest as usual.
            refine_rows: (B,) bool, the shapes to refine (default: all of them).

        Returns:
            ``blocks`` (B, K, 3, 8) int64 (rounded arguments), and with ``soft``
            ``probs`` (B, K, 3, 22) and ``args`` (B, K, 3, 7), the expected argument
            values under the predicted distributions.
        """
        from img2prog.core.check import check_shape
        from img2prog.executor.refine import polish_programs, refine_blocks, settle_programs, sort_blocks
        from img2prog.executor.symbolic import execute

        g = str(self.cfg.grid)
        check_shape(target, ["B", "1", g, g, g], name="target")
        B, N, dev = target.shape[0], target.shape[-1], target.device
        if refine_rows is not None:
            check_shape(refine_rows, [str(B)], name="refine_rows")
        K = self.cfg.blocks
        blocks = torch.zeros(B, K, C.NUM_STEPS, C.ROW_WIDTH, dtype=torch.long, device=dev)
        probs = target.new_zeros(B, K, C.NUM_STEPS, C.VOCAB_SIZE)
        raw = target.new_zeros(B, K, C.NUM_STEPS, C.MAX_ARGS)
        touched = torch.zeros(B, dtype=torch.bool, device=dev)  # refine changed a block
        margin = target.new_full((B, K), float("inf"))  # how sure each block's first token was
        second = torch.zeros(B, K, dtype=torch.long, device=dev)  # and the runner-up
        third = torch.zeros_like(second)  # (for the prior's check)
        # the shapes still drawing, and their state: a finished program's later blocks
        # stay vacant, and its rows leave these tensors (gathered once, not every block)
        idx = torch.arange(B, device=dev)
        # the target's half of the first convolution is the same for every block
        encoder = self.encoder if self.training else self.encoder.folded()
        tstem = encoder.stem_conv(target.contiguous(memory_format=torch.channels_last_3d), 0, 1, bias=True)
        cnv = torch.zeros_like(target)
        tgt_on = target[:, 0] > 0.5
        h = target.new_zeros(B, self.cfg.hidden)
        c = torch.zeros_like(h)
        if extend is not None:  # the given blocks, then one forced to draw
            given = (extend[:, :, 0, 0] != C.ID_VACANT).long().cumprod(1).sum(1)  # (B,) leading blocks
            force = torch.full((B, K), -1, dtype=torch.long, device=dev) if force is None else force.clone()
            sel = (given > 0) & (given < K)  # rows without given blocks decode as usual
            at = force[sel, given[sel]]
            force[sel, given[sel]] = torch.where(at >= 0, at, -2)  # a token given stays
        for k in range(K):
            n = len(idx)
            part = encoder.stem_conv(cnv.contiguous(memory_format=torch.channels_last_3d), 1, 2, bias=False)
            feat = encoder.head(encoder.stem_rest(part + tstem)).to(h.dtype)
            hk, ck = h, c = self.block_lstm(feat, (h, c))
            prev_tok = torch.full((n,), C.VOCAB_SIZE, dtype=torch.long, device=dev)
            prev_args = target.new_zeros(n, C.MAX_ARGS)
            state = None
            alt_p = target.new_zeros(n, C.NUM_STEPS, C.MAX_ARGS)  # second choices, for refine
            alt_v = torch.zeros(n, C.NUM_STEPS, C.MAX_ARGS, dtype=torch.long, device=dev)
            blk = torch.zeros(n, C.NUM_STEPS, C.ROW_WIDTH, dtype=torch.long, device=dev)
            for s in range(C.NUM_STEPS):
                logits, state = self._steps(hk, prev_tok, prev_args, state)
                tok = logits.argmax(-1)
                if s == 0:
                    top = logits.float().softmax(-1).topk(3, -1)
                    margin[idx, k] = (top.values[:, 0] - top.values[:, 1]).to(margin.dtype)
                    second[idx, k], third[idx, k] = top.indices[:, 1], top.indices[:, 2]
                    if force is not None:
                        f = force[idx, k]
                        tok = torch.where(f >= 0, f, tok)
                        tok = torch.where(f == -2, logits[:, 1:C.ID_END].argmax(-1) + 1, tok)
                alog = self._arg_logits(state[0], tok).float()
                a = alog.argmax(-1) + C.ARG_MIN
                if refine:
                    top = alog.softmax(-1).topk(2, -1)
                    alt_p[:, s] = top.values[..., 1] * arg_mask(tok)
                    alt_v[:, s] = top.indices[..., 1] + C.ARG_MIN
                blk[:, s, 0], blk[:, s, 1:] = tok, a
                if soft:
                    probs[idx, k, s] = logits.softmax(-1).to(probs.dtype)
                    raw[idx, k, s] = expected_args(alog).to(raw.dtype)
                prev_tok, prev_args = tok, a.to(target.dtype)
            blk = _mask_unused(blk)
            blk[blk[:, 0, 0] == C.ID_VACANT] = 0  # a vacant first token stops the program: the block is empty
            if refine:
                p, i = alt_p.flatten(1).topk(min(refine, C.NUM_STEPS * C.MAX_ARGS), 1)
                moves = torch.stack([torch.where(p >= C.REFINE_MIN_P, i // C.MAX_ARGS, -1), i % C.MAX_ARGS,
                                     alt_v.flatten(1).gather(1, i)], -1)
                if refine_rows is not None:
                    moves[~refine_rows[idx], :, 0] = -1  # step -1: no proposal
                new = refine_blocks(tgt_on, cnv[:, 0] > 0.5, blk, moves)
                touched[idx] |= (new != blk).flatten(1).any(1)
                blk = new
            if extend is not None:
                kept = given[idx] > k
                blk[kept] = extend[idx[kept], k]
            blocks[idx, k] = blk
            go = blk[:, 0, 0] != C.ID_VACANT
            if not bool(go.any()):
                break
            if not bool(go.all()):
                go = go.nonzero(as_tuple=True)[0]
                idx, tgt_on, cnv, tstem, h, c, blk = (x[go] for x in (idx, tgt_on, cnv, tstem, h, c, blk))
            # a program draws the union of its blocks: the canvas gains block k's drawing
            cnv = cnv.maximum(execute(blk[:, None], size=N).unsqueeze(1).to(target.dtype))
        blocks = _mask_unused(blocks)
        if polish:
            blocks = polish_programs(target[:, 0] > 0.5, blocks, rounds=polish)
        if retry or (append and polish):
            blocks = self._retry(target, blocks, margin, second, touched, retry=retry,
                                 append=append and bool(polish), refine=refine, polish=polish)
        if polish:
            blocks = self._finish(target, blocks, refine=refine, polish=polish, refit=refit, sidestep=sidestep,
                                  append=append)
        if retry and polish and C.RESCUE_BLOCKS:
            blocks = self._rescue(target, blocks, refine=refine, polish=polish, refit=refit, sidestep=sidestep,
                                  append=append)
        if settle:
            searched = blocks
            blocks = settle_programs(blocks, size=N, order=order)
            if polish and refit:  # edits the settled form offers (parts written twice over hide them)
                searched = sort_blocks(searched) if order else searched  # sorting alone is no rewrite
                blocks = self._settled_again(target, blocks, refine=refine, polish=polish, sidestep=sidestep,
                                             append=append, order=order,
                                             changed=(blocks != searched).flatten(1).any(1))
        if retry and polish and C.PRIOR_RECHECK:
            blocks = self._reconsider(target, blocks, polish=polish, settled=settle, order=order,
                                      redecode=(margin, torch.stack([second, third], -1), refine))
        out = {"blocks": blocks}
        if soft:
            out.update(probs=probs, args=raw)
        return out

    def _finish(self, target, blocks, *, refine: int, polish: int, refit: bool, sidestep: int,
                append: bool) -> torch.Tensor:
        """The steps of :meth:`infer` after the retries, for shapes not drawn exactly:
        refits, the sidestep, the second append and the refits again, missed parts.
        (B, 1, N, N, N), (B, K, 3, 8) -> (B, K, 3, 8)."""
        from img2prog.executor.refine import sidestep_programs

        tgt = target[:, 0] > 0.5
        if refit:  # the tilted backs and segments no edit so far could fix
            blocks = fitted = _refit(tgt, blocks, polish=polish)
        if sidestep:  # fixes that have to pass a plateau first
            blocks = sidestep_programs(tgt, blocks, width=sidestep, rounds=min(polish, C.SIDESTEP_ROUNDS))
        if append and refit:  # a part missed, now that the rest is right
            blocks = self._append_again(target, blocks, refine=refine, polish=polish)
            # and the refits again where the steps since changed a shape still not drawn
            # (a loop whose part the sidestep or the append placed right only now)
            blocks = _refit(tgt, blocks, polish=polish, rows=(blocks != fitted).flatten(1).any(1).nonzero(as_tuple=True)[0])
        if refit:  # small parts nothing so far drew
            blocks = _add_missed(tgt, blocks, polish=polish)
        return blocks

    def _rescue(self, target, blocks, *, refine: int, polish: int, refit: bool, sidestep: int,
                append: bool) -> torch.Tensor:
        """The last search step of :meth:`infer`, for shapes drawn worse than
        ``C.RETRY_MIN_IOU``: the network misread them from an early block on, and
        every retry went on from the misreading (a seat 12 voxels thick read as a thin
        seat on a tall support).  Each is decoded again once for every statement ID as
        the first token of each of its first ``C.RESCUE_BLOCKS`` blocks, however
        unlikely the network found it (measured: the IDs that recover such shapes rank
        7th to 20th), and refined; of these, the one drawn best is polished and kept
        where it raises the IoU, and searched on (:meth:`_finish`) where it is then
        drawn within ``C.RETRY_MIN_IOU`` (of exact drawings, one whose canonical form
        templates write, as in the retries).  (B, 1, N, N, N), (B, K, 3, 8) -> (B, K, 3, 8)."""
        from img2prog.executor.refine import first_best, polish_programs
        from img2prog.executor.symbolic import execute
        from img2prog.metrics.shape import iou_batch

        tgt = target[:, 0] > 0.5
        N, K, dev = tgt.shape[-1], blocks.shape[1], blocks.device
        cur = iou_batch(tgt, execute(blocks, size=N))
        low = ((cur < C.RETRY_MIN_IOU) & tgt.flatten(1).any(1)).nonzero(as_tuple=True)[0]  # (an empty input: a warm-up)
        if not len(low):
            return blocks
        tokens = torch.arange(1, C.ID_END, device=dev)
        shape, k, tok = (g.flatten() for g in torch.meshgrid(
            low, torch.arange(min(C.RESCUE_BLOCKS, K), device=dev), tokens, indexing="ij"))
        force = torch.full((len(shape), K), -1, dtype=torch.long, device=dev)
        force[torch.arange(len(shape), device=dev), k] = tok
        alt = torch.cat([self.infer(target[shape[i:i + C.RESCUE_CHUNK]], refine=refine, settle=False, refit=False,
                                    sidestep=0, append=False, force=force[i:i + C.RESCUE_CHUNK])["blocks"]
                         for i in range(0, len(shape), C.RESCUE_CHUNK)])
        score = iou_batch(tgt[shape], execute(alt, size=N))
        if C.PRIOR_RECHECK:  # of exact drawings, one a template would write
            exact = score >= 1
            score[exact] += C.PRIOR_BONUS * (exact_share(alt[exact], tgt[shape[exact]], drawn_exact=exact[exact]) > 0)
        first = first_best(score, shape, torch.zeros_like(cur))
        won = (first < len(alt)).nonzero(as_tuple=True)[0]
        if not len(won):
            return blocks
        fixed = polish_programs(tgt[won], alt[first[won]], rounds=polish)
        got = iou_batch(tgt[won], execute(fixed, size=N))
        better = got > cur[won]
        won, fixed, got = won[better], fixed[better], got[better]
        blocks = blocks.clone()
        blocks[won] = fixed
        on = won[got >= C.RETRY_MIN_IOU]
        if len(on):
            blocks[on] = self._finish(target[on], blocks[on], refine=refine, polish=polish, refit=refit,
                                      sidestep=sidestep, append=append)
        return blocks

    def _settled_again(self, target, blocks, *, refine: int, polish: int, sidestep: int,
                       append: bool, order: bool = True, changed: torch.Tensor | None = None) -> torch.Tensor:
        """The second pass of :meth:`infer`: settled programs (B, K, 3, 8) still not
        drawing their target, of those settling rewrote (``changed`` (B,) bool, default
        all; it is the same search again on the rest), are polished again and go through
        :meth:`_finish` once more, settled, and kept where that raises the IoU.
        Settling writes parts the search drew twice over, or as overlapping pieces, as
        one, and only then does a single edit reach some fixes (a seat one layer too
        thick over a support one layer too short, drawn as two pieces of seat).
        (B, K, 3, 8) -> same."""
        from img2prog.executor.refine import polish_programs, settle_programs
        from img2prog.executor.symbolic import execute
        from img2prog.metrics.shape import iou_batch

        tgt = target[:, 0] > 0.5
        N = tgt.shape[-1]
        cur = iou_batch(tgt, execute(blocks, size=N))
        rows = ((cur < 1) & (True if changed is None else changed)).nonzero(as_tuple=True)[0]
        if not len(rows):
            return blocks
        alt = polish_programs(tgt[rows], blocks[rows], rounds=polish)
        alt = settle_programs(self._finish(target[rows], alt, refine=refine, polish=polish, refit=True,
                                           sidestep=sidestep, append=append), size=N, order=order)
        better = iou_batch(tgt[rows], execute(alt, size=N)) > cur[rows]
        blocks = blocks.clone()
        blocks[rows[better]] = alt[better]
        return blocks

    def _retry(self, target, blocks, margin, second, touched, *, retry: int, append: bool, refine: int,
               polish: int) -> torch.Tensor:
        """The ``retry`` and ``append`` steps of :meth:`infer`, decoded in one batch:
        (B, K, 3, 8) -> same."""
        from img2prog.executor.refine import first_best
        from img2prog.executor.symbolic import execute
        from img2prog.metrics.shape import iou_batch

        tgt = target[:, 0] > 0.5
        K, dev = margin.shape[1], blocks.device
        cur = iou_batch(tgt, execute(blocks, size=tgt.shape[-1]))
        near = ((cur < 1) & (cur >= C.RETRY_MIN_IOU)).nonzero(as_tuple=True)[0] if retry else cur.new_zeros(0).long()
        # a very near miss retries every block it decoded: a small part missed anywhere
        most = min(max(retry, C.RETRY_ALL_BLOCKS), K) if retry else 0
        m, k = margin[near].topk(most, 1, largest=False)
        shape = near[:, None].expand_as(k)
        count = torch.where(cur[near] >= C.RETRY_ALL_MIN_IOU, most, min(retry, K))
        ok = torch.isfinite(m) & (torch.arange(most, device=dev)[None] < count[:, None])  # up to the first vacant one
        shape, k = shape[ok], k[ok]
        force = torch.full((len(shape), K), -1, dtype=torch.long, device=dev)
        force[torch.arange(len(shape), device=dev), k] = second[shape, k]
        extend = torch.zeros(len(shape), *blocks.shape[1:], dtype=blocks.dtype, device=dev)
        if append:  # every shape not drawn exactly, with room for a block, goes on from its program
            more = ((cur < 1) & (blocks[:, -1, 0, 0] == C.ID_VACANT)).nonzero(as_tuple=True)[0]
            # first: of two drawings as good, the one going on from the program wins
            shape = torch.cat([more, shape])
            force = torch.cat([torch.full((len(more), K), -1, dtype=torch.long, device=dev), force])
            extend = torch.cat([blocks[more], extend])
        # the network's own decoding where refining changed it; first: of two drawings as
        # good, the network's wins
        plain = touched & (cur < 1) if retry and refine and C.RETRY_UNREFINED else torch.zeros_like(touched)
        plain = plain.nonzero(as_tuple=True)[0]
        shape = torch.cat([plain, shape])
        force = torch.cat([torch.full((len(plain), K), -1, dtype=torch.long, device=dev), force])
        extend = torch.cat([torch.zeros(len(plain), *blocks.shape[1:], dtype=blocks.dtype, device=dev), extend])
        if not len(shape):
            return blocks
        rows = torch.ones(len(shape), dtype=torch.bool, device=dev)
        rows[:len(plain)] = False
        alt = self.infer(target[shape], refine=refine, polish=polish, settle=False, refit=False,
                         sidestep=0, append=False, force=force, extend=extend, refine_rows=rows)["blocks"]
        sc = iou_batch(tgt[shape], execute(alt, size=tgt.shape[-1]))
        if C.PRIOR_RECHECK:  # of two exact drawings or more, one a template would write
            exact = sc >= 1
            tied = torch.zeros(len(tgt), dtype=torch.long, device=dev).index_add_(0, shape, exact.long())[shape] > 1
            tied &= exact
            if bool(tied.any()):
                sc[tied] += C.PRIOR_BONUS * (exact_share(alt[tied], tgt[shape[tied]], drawn_exact=exact[tied]) > 0)
        first = first_best(sc, shape, cur)
        won = (first < len(sc)).nonzero(as_tuple=True)[0]
        blocks = blocks.clone()
        blocks[won] = alt[first[won]]
        return blocks

    def _append_again(self, target, blocks, *, refine: int, polish: int) -> torch.Tensor:
        """The second append of :meth:`infer`: shapes still not drawn exactly, within
        ``C.RETRY_MIN_IOU``, are decoded on from their program as it stands after the
        refits (a part the first append could not place while others were wrong),
        refined, polished and refitted; kept when it raises the IoU.
        (B, K, 3, 8) -> same."""
        from img2prog.executor.refine import first_best
        from img2prog.executor.symbolic import execute
        from img2prog.metrics.shape import iou_batch

        tgt = target[:, 0] > 0.5
        cur = iou_batch(tgt, execute(blocks, size=tgt.shape[-1]))
        room = blocks[:, -1, 0, 0] == C.ID_VACANT
        rows = ((cur < 1) & (cur >= C.RETRY_MIN_IOU) & room).nonzero(as_tuple=True)[0]
        if not len(rows):
            return blocks
        alt = self.infer(target[rows], refine=refine, polish=polish, settle=False, sidestep=0, append=False,
                         extend=blocks[rows])["blocks"]
        sc = iou_batch(tgt[rows], execute(alt, size=tgt.shape[-1]))
        first = first_best(sc, rows, cur)
        won = (first < len(sc)).nonzero(as_tuple=True)[0]
        blocks = blocks.clone()
        blocks[won] = alt[first[won]]
        return blocks

    def _reconsider(self, target, blocks, *, polish: int, settled: bool, order: bool = True,
                    redecode=None) -> torch.Tensor:
        """The prior check of :meth:`infer`: programs (B, K, 3, 8) drawing their target
        exactly whose canonical form (``blocks`` itself when ``settled``) is
        implausible under the template prior are rewritten, in stages, the second
        only for the shapes the earlier ones found nothing for: (1) each part's
        statement ID changed, its arguments kept or rewritten to draw the same box
        (``_box_swaps``), and each part with a height cut in two at every layer, one
        half with any ID; (2) two parts' IDs changed so; (3) each block dropped, the
        tilted backs refitted (a back written as pieces) and the rest polished; (4) each
        plain part grown into voxels the program draws anyway and written as every box ID
        (``_grows``: a part cut short where another hides the rest); (5) those grown
        programs, settled, with one part's ID changed as in (1) (a desk's panel grown
        over its locker, written as a panel, and the locker's beam written as a
        locker); (6) with ``redecode`` (``margin`` (B, K) and ``others`` (B, K, R) of the first decoding:
        how sure each block's first token was and the network's next R choices;
        ``refine``), new decodings, R per decoded block, its first token forced to
        one of those, polished (a layer the network wrote as bars).  Of a
        stage's exact programs with a plausible canonical form, the one whose multiset
        of block kinds templates write most often (the first of those) replaces the
        shape's (settled when ``settled``).  Rewrites first: a decoding costs a network
        pass per block, and few shapes get this far.  (B, K, 3, 8) -> same."""
        from img2prog.data.prior import load_prior
        from img2prog.executor.refine import (_draws_as, _drops, first_best, nest_shifted_copies,
                                              polish_programs, refit_backs, settle_programs)
        from img2prog.executor.symbolic import execute
        from img2prog.metrics.shape import iou_batch

        tgt = target[:, 0] > 0.5
        N, dev = tgt.shape[-1], blocks.device
        exact = _draws_as(blocks, tgt, size=N)
        odd = exact & (exact_share(blocks, tgt, settled=settled, drawn_exact=exact) == 0)
        odd = odd.nonzero(as_tuple=True)[0]
        blocks = blocks.clone()

        def exact_forms(alt, owner, odd, *, ranged_first: bool):  # rewrites (M, K, 3, 8) of shapes
            # odd[owner] that draw them, settled, within the prior's ranges: of the rewrite itself
            # (a cheap filter first, for the larger sets), or once copies are nested (two loops
            # of one pair of beams, one written as bars, are one nested loop)
            prior = load_prior()
            if ranged_first:
                fits = torch.from_numpy(prior.in_range(alt)).to(dev)
                alt, owner = alt[fits], owner[fits]
            same = _draws_as(alt, tgt[odd[owner]], size=N)
            alt, owner = alt[same], owner[same]
            if not ranged_first:
                fits = torch.from_numpy(prior.in_range(nest_shifted_copies(alt, size=N))).to(dev)
                alt, owner = alt[fits], owner[fits]
            return (settle_programs(alt, size=N, order=order) if settled else alt), odd[owner]

        def rewrites(odd):  # a locker written as a bar or as a sideboard; a seat and the base under it as one base
            (sw, so), (bx, bo), (sp, po) = _id_swaps(blocks[odd]), _box_swaps(blocks[odd]), _splits(blocks[odd])
            mg, mo = _back_merges(blocks[odd])  # a back as two
            a, sa = exact_forms(torch.cat([sw, bx, mg]), torch.cat([so, bo, mo]), odd, ranged_first=False)
            b, sb = exact_forms(sp, po, odd, ranged_first=True)  # every layer, every ID: many
            return torch.cat([a, b]), torch.cat([sa, sb])

        def twice(odd):  # two parts at once: a back written as a panel, the back support under it as a beam
            (sw, so), (bx, bo) = _id_swaps(blocks[odd]), _box_swaps(blocks[odd])
            one, owner = torch.cat([sw, bx]), torch.cat([so, bo])
            # the first change must bring a block the prior's ranges do not hold into them
            prior = load_prior()
            outside = torch.from_numpy((~prior.blocks_in_range(blocks[odd])).sum(1)).to(dev)
            fewer = torch.from_numpy((~prior.blocks_in_range(one)).sum(1)).to(dev) < outside[owner]
            one, owner = one[fewer], owner[fewer]
            same = _draws_as(one, tgt[odd[owner]], size=N)
            one, owner = one[same], owner[same]
            (sw, so), (bx, bo) = _id_swaps(one), _box_swaps(one)
            return exact_forms(torch.cat([sw, bx]), owner[torch.cat([so, bo])], odd, ranged_first=True)

        def drawing(alt, shape):  # of programs (M, K, 3, 8) of shapes ``shape``, those drawing them,
            # settled when asked (the rest score 0: settling costs a pass of every rule)
            same = _draws_as(alt, tgt[shape], size=N)
            alt, shape = alt[same], shape[same]
            return (settle_programs(alt, size=N, order=order) if settled else alt), shape

        def drops(odd):  # a part written twice over, once as templates would not; a back as pieces
            dropped, owner = _drops(blocks[odd])
            goal = tgt[odd[owner]]
            fixed = polish_programs(goal, refit_backs(goal, dropped), rounds=min(polish, C.PRIOR_DROP_ROUNDS))
            return drawing(fixed, odd[owner])

        def grows(odd):  # a part cut short where another hides the rest: a desk's side panel read as a beam
            alt, owner = _grows(blocks[odd], tgt[odd], size=N)  # each draws its shape, by making
            # the block changed must lie in the prior's ranges; the others may not yet (a face
            # the grown part now hides still where the network put it, until settled)
            changed = (alt != blocks[odd[owner]]).flatten(2).any(2)
            fits = torch.from_numpy(load_prior().blocks_in_range(alt)).to(dev)
            keep = (fits | ~changed).all(1)
            alt, owner = alt[keep], owner[keep]
            canon = settle_programs(alt, size=N, order=order)
            grown.update(alt=canon, shape=odd[owner])  # for the next stage
            return (canon if settled else alt), odd[owner]

        def grows_twice(odd):  # and another part's ID changed: a desk's panel grown, the locker it hid a panel
            mine = torch.isin(grown["shape"], odd)
            alt, owner = grown["alt"][mine], torch.searchsorted(odd, grown["shape"][mine])  # odd is sorted
            (sw, so), (bx, bo) = _id_swaps(alt), _box_swaps(alt)
            return exact_forms(torch.cat([sw, bx]), owner[torch.cat([so, bo])], odd, ranged_first=True)

        def decodings(odd):  # a part written as another the network thought second likeliest
            margin, others, refine = redecode
            K, R = others.shape[1:]
            shape, k, r = torch.isfinite(margin[odd])[..., None].expand(-1, -1, R).nonzero(as_tuple=True)
            shape = odd[shape]
            force = torch.full((len(shape), K), -1, dtype=torch.long, device=dev)
            force[torch.arange(len(shape), device=dev), k] = others[shape, k, r]
            alt = self.infer(target[shape], refine=refine, settle=False, refit=False, sidestep=0,
                             append=False, force=force)["blocks"]
            goal = tgt[shape]
            # polished only where already close, as retries are (most forced tokens lead far off)
            near = iou_batch(goal, execute(alt, size=N)) >= C.RETRY_MIN_IOU
            return drawing(polish_programs(goal[near], alt[near], rounds=polish), shape[near])

        grown = {}
        stages = (rewrites, twice, drops, grows, grows_twice) + ((decodings,) if redecode is not None else ())
        for stage in stages:  # cheap first
            if not len(odd):
                break
            alt, shape = stage(odd)
            share = exact_share(alt, tgt[shape], settled=settled)
            first = first_best(share, shape, share.new_zeros(len(tgt)))
            won = (first < len(alt)).nonzero(as_tuple=True)[0]
            blocks[won] = alt[first[won]]
            odd = odd[(first[odd] == len(alt))]
        return blocks


class GeneratorPair(nn.Module):
    """Two generators trained apart, inferring as one.

    With the full search (``retry`` and ``polish``), the shapes the first generator's
    search leaves not drawn exactly, or drawn exactly only by a program no template
    would write (:func:`exact_share` 0), are inferred again by the second with the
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
        """:meth:`ProgramGenerator.infer` of the first, the second's where it does better."""
        from img2prog.executor.symbolic import execute
        from img2prog.metrics.shape import iou_batch

        out = self.first.infer(target, **search)
        internal = search.get("soft") or any(search.get(k) is not None for k in ("force", "extend", "refine_rows"))
        if internal or not (search.get("retry") and search.get("polish")):
            return out
        blocks, tgt = out["blocks"], target[:, 0] > 0.5
        N, settled = tgt.shape[-1], search.get("settle", True)
        iou = iou_batch(tgt, execute(blocks, size=N))
        share = exact_share(blocks, tgt, settled=settled, drawn_exact=iou == 1)
        again = (((iou < 1) | (share == 0)) & tgt.flatten(1).any(1)).nonzero(as_tuple=True)[0]
        if not len(again):
            return out
        alt = self.second.infer(target[again], **search)["blocks"]
        iou2 = iou_batch(tgt[again], execute(alt, size=N))
        share2 = exact_share(alt, tgt[again], settled=settled, drawn_exact=iou2 == 1)
        better = (iou2 > iou[again]) | ((iou2 == 1) & (iou[again] == 1) & (share2 > 0))
        blocks = blocks.clone()
        blocks[again[better]] = alt[better]
        return {"blocks": blocks}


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


def _refit(target: torch.Tensor, blocks: torch.Tensor, *, polish: int, rows: torch.Tensor | None = None):
    """The refits of :meth:`ProgramGenerator.infer` (seat columns, tilted backs, missed
    stars, stars, segments, loops, bars on beams, rear posts, rear pairs), each
    program they move polished again; only the shapes ``rows`` when given.  Each refit
    keeps a change only where it raises the IoU, so shapes drawn exactly are left out
    from the start (most of a batch: each refit would score them again).
    (B, N, N, N) bool, (B, K, 3, 8) -> (B, K, 3, 8)."""
    from img2prog.executor.refine import _draws_as

    blocks = blocks.clone()
    rows = torch.arange(len(blocks), device=blocks.device) if rows is None else rows
    if len(rows):
        rows = rows[~_draws_as(blocks[rows], target[rows], size=target.shape[-1])]
    if len(rows):
        blocks[rows] = _refit_all(target[rows], blocks[rows], polish=polish)
    return blocks


def _refit_all(target: torch.Tensor, blocks: torch.Tensor, *, polish: int) -> torch.Tensor:
    """:func:`_refit`'s chain on every shape.  (B, N, N, N) bool, (B, K, 3, 8) -> same."""
    from img2prog.executor.refine import (add_missed_stars, polish_programs, refit_backs, refit_bars_on_beams,
                                          refit_columns, refit_lines, refit_loops, refit_rear_pairs,
                                          refit_rear_posts, refit_spokes, unwrap_single_loops)

    blocks = blocks.clone()
    plain = unwrap_single_loops(blocks)  # a part in loops of one copy is a part the loop refit may wrap
    fit = refit_backs(target, refit_columns(target, plain))
    fit = refit_lines(target, refit_spokes(target, add_missed_stars(target, fit)))
    fit = refit_rear_posts(target, refit_bars_on_beams(target, refit_loops(target, fit)))
    fit = refit_rear_pairs(target, fit)
    moved = (fit != plain).flatten(1).any(1).nonzero(as_tuple=True)[0]
    if len(moved):
        blocks[moved] = polish_programs(target[moved], fit[moved], rounds=polish)
    return blocks


def _add_missed(target: torch.Tensor, blocks: torch.Tensor, *, polish: int) -> torch.Tensor:
    """The missed-part step of :meth:`ProgramGenerator.infer`: for shapes drawn at least
    ``C.MISSED_MIN_IOU`` well, the best of :func:`~img2prog.executor.refine.missed_parts`
    (of exact ones, one a template would write first), polished, where it raises the
    IoU; a program with no room for a block is settled first (parts written twice
    over, loops written as copies).  Up to ``C.MISSED_ROUNDS`` times, each after the
    first only for the shapes the one before gained a part for and did not make exact
    (two parts missed: an arm's beams and the back support).
    (B, N, N, N) bool, (B, K, 3, 8) -> (B, K, 3, 8)."""
    rows = torch.arange(len(blocks), device=blocks.device)
    blocks = blocks.clone()
    for _ in range(C.MISSED_ROUNDS):
        new, gained = _add_missed_once(target[rows], blocks[rows], polish=polish)
        blocks[rows] = new
        rows = rows[gained]
        if not len(rows):
            break
    return blocks


def _add_missed_once(target: torch.Tensor, blocks: torch.Tensor, *, polish: int):
    """One round of :func:`_add_missed`: the programs and (B,) bool, those that gained a
    part and still do not draw their shape exactly."""
    from img2prog.executor.refine import first_best, missed_parts, polish_programs, settle_programs
    from img2prog.executor.symbolic import execute
    from img2prog.metrics.shape import iou_batch

    N = target.shape[-1]
    none = torch.zeros(len(blocks), dtype=torch.bool, device=blocks.device)
    cur = iou_batch(target, execute(blocks, size=N))
    rows = ((cur < 1) & (cur >= C.MISSED_MIN_IOU)).nonzero(as_tuple=True)[0]
    if not len(rows):
        return blocks, none
    base = blocks[rows]
    full = base[:, -1, 0, 0] != C.ID_VACANT  # settled, a program often takes fewer blocks
    if bool(full.any()):
        base[full] = settle_programs(base[full], size=N)
    cand, own = missed_parts(target[rows], base)
    if not len(cand):
        return blocks, none
    shape = rows[own]
    sc = iou_batch(target[shape], execute(cand, size=N))
    exact = sc >= 1
    if C.PRIOR_RECHECK and bool(exact.any()):
        sc[exact] += C.PRIOR_BONUS * (exact_share(cand[exact], target[shape[exact]], drawn_exact=exact[exact]) > 0)
    first = first_best(sc, shape, cur)
    won = (first < len(sc)).nonzero(as_tuple=True)[0]
    blocks = blocks.clone()
    if len(won):
        blocks[won] = polish_programs(target[won], cand[first[won]], rounds=polish)
    gained = none.clone()
    gained[won] = iou_batch(target[won], execute(blocks[won], size=N)) < 1
    return blocks, gained


_PART_IDS = tuple(i for i in range(C.ID_LEG_CUBOID, C.ID_TRANSLATE) if i != C.ID_LINE)
"""The statement IDs a part's box can be rewritten as (a segment's arguments are no box)."""


def _id_swaps(blocks: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Every program of ``blocks`` (B, K, 3, 8) with one part's statement ID (a draw, or
    a loop's body) replaced by another draw ID, the arguments kept: (S, K, 3, 8) and
    their shape indices (S,)."""
    tok = blocks[..., 0]
    part = (tok != C.ID_VACANT) & (tok != C.ID_TRANSLATE) & (tok != C.ID_ROTATE)
    b, k, st = part.nonzero(as_tuple=True)
    ids = torch.tensor(_PART_IDS, device=blocks.device)
    b, k, st = (x.repeat_interleave(len(ids)) for x in (b, k, st))
    new = ids.repeat(len(b) // len(ids))
    keep = new != tok[b, k, st]
    b, k, st, new = b[keep], k[keep], st[keep], new[keep]
    out = blocks[b].clone()
    out[torch.arange(len(b), device=blocks.device), k, st, 0] = new
    return _mask_unused(out), b


_BOX_IDS = tuple(sorted(C.CORNER_CUBOIDS | C.CENTRED_RECTANGLES | C.CENTRED_SQUARES | {C.ID_SIDEBOARD, C.ID_BACK}))
"""The statement IDs that draw a plain box, each with its own way of writing it (a back
untilted)."""


def _box_swaps(blocks: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Every program of ``blocks`` (B, K, 3, 8) with one part drawing a plain box
    (``_BOX_IDS``) written as another such ID drawing the same box, its arguments
    rewritten for that ID: a corner and a span, or a centre and a half span, which
    needs an even span, and a square's two equal ones (a locker written as the
    sideboard of its box; a back untilted).  A tilted back counts as the box of its
    layers before the first shift, the rest of it dropped (a back support written as
    a back tilted by one, its shifted layers hidden in the back above).  (S, K, 3, 8)
    and their shape indices (S,)."""
    from img2prog.executor.refine import _id_mask
    from img2prog.executor.symbolic import row_bounds

    tok = blocks[..., 0]
    rows = blocks.clone()
    tilted = (tok == C.ID_BACK) & (blocks[..., 7] != 0)
    if bool(tilted.any()):  # its leading layers: round(tilt * k / t) == 0, as the executor shifts them
        t = rows[..., 4].clamp(min=1)
        layer = torch.arange(C.GRID_SIZE, device=blocks.device)
        shift = torch.round(rows[..., 7, None].double() * layer / t[..., None].double())
        lead = ((shift == 0) & (layer < t[..., None])).long().cumprod(-1).sum(-1)
        tilted &= (lead > 0) & (lead < rows[..., 4])
        rows[..., 4] = torch.where(tilted, lead, rows[..., 4])
        rows[..., 7] = torch.where(tilted, 0, rows[..., 7])
    boxes = _id_mask(tok, _BOX_IDS) & ((tok != C.ID_BACK) | (blocks[..., 7] == 0) | tilted)
    b, k, st = boxes.nonzero(as_tuple=True)
    box = row_bounds(rows[b, k, st]) - C.CENTER  # (n, 6) [lo0, lo1, lo2, hi0, hi1, hi2]
    lo, span = box[:, :3], box[:, 3:] - box[:, :3]
    out, owner = [], []
    for new in _BOX_IDS:
        row = torch.zeros(len(b), C.ROW_WIDTH, dtype=blocks.dtype, device=blocks.device)
        row[:, 0], row[:, 1], row[:, 4] = new, lo[:, 0], span[:, 0]
        ok = (tok[b, k, st] != new) | tilted[b, k, st]
        centred = [new in C.CENTRED_RECTANGLES | C.CENTRED_SQUARES | C.CENTRED_A1_PANELS,
                   new in C.CENTRED_RECTANGLES | C.CENTRED_SQUARES]
        for j in (1, 2):  # a1, a2
            if centred[j - 1]:
                ok &= span[:, j] % 2 == 0
                row[:, 1 + j], row[:, 4 + j] = lo[:, j] + span[:, j] // 2, span[:, j] // 2
            else:
                row[:, 1 + j], row[:, 4 + j] = lo[:, j], span[:, j]
        if new in C.CENTRED_SQUARES:
            ok &= span[:, 1] == span[:, 2]
            row[:, 6] = 0
        ok &= (row[:, 1:] >= C.ARG_MIN).all(1) & (row[:, 1:] <= C.ARG_MAX).all(1)
        prog = blocks[b[ok]].clone()
        prog[torch.arange(int(ok.sum()), device=blocks.device), k[ok], st[ok]] = row[ok]
        out.append(prog)
        owner.append(b[ok])
    return torch.cat(out), torch.cat(owner)


def _grows(blocks: torch.Tensor, drawn: torch.Tensor, *, size: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Every program of ``blocks`` (B, K, 3, 8) with one part drawing a plain box
    (``_BOX_IDS``, not in a rotation) grown into voxels the program draws anyway (its
    drawing ``drawn`` (B, N, N, N) unchanged): written as a corner cuboid of its box,
    each face pushed out while the drawing stays, all six faces in turn, and also each
    face alone; then that part as every box ID drawing the grown box (``_box_swaps``).
    Settling only ever pulls hidden faces in, so a part the network cut short where
    another hid the rest (a desk's side panel read as a beam, the locker beside it
    reaching over the panel's place) needs this to be written as templates write it.
    (S, K, 3, 8) and their shape indices (S,)."""
    from img2prog.executor.refine import _FACE_EDITS, _draws_as, _id_mask
    from img2prog.executor.symbolic import row_bounds

    # a corner cuboid's face moved out by one: settling's move in, inverted
    edits = {f: tuple((col, -d) for col, d in e) for f, e in _FACE_EDITS.items() if f != "centred_end"}
    tok = blocks[..., 0]
    boxes = _id_mask(tok, _BOX_IDS) & ((tok != C.ID_BACK) | (blocks[..., 7] == 0))
    boxes &= (tok[..., :1] != C.ID_ROTATE)  # a rotation's copies are no boxes of one frame
    b, k, st = boxes.nonzero(as_tuple=True)
    if not len(b):
        return blocks[:0], b
    box = row_bounds(blocks[b, k, st]) - C.CENTER
    corner = torch.zeros(len(b), C.ROW_WIDTH, dtype=blocks.dtype, device=blocks.device)
    corner[:, 0] = C.ID_LOCKER
    corner[:, 1:4], corner[:, 4:7] = box[:, :3], box[:, 3:] - box[:, :3]
    base = blocks[b].clone()
    n = torch.arange(len(b), device=blocks.device)
    base[n, k, st] = corner
    half = C.GRID_SIZE // 2

    faces = list(edits)
    slot = torch.full((len(faces), 2), 0, dtype=torch.long, device=blocks.device)  # (face, pair): column
    delta = torch.zeros_like(slot)
    for f, face in enumerate(faces):
        for q, (col, d) in enumerate(edits[face]):
            slot[f, q], delta[f, q] = col, d

    def push(progs: torch.Tensor, face: torch.Tensor) -> torch.Tensor:
        """Programs (M, K, 3, 8), each ``base``'s program ``j % len(base)`` with its part
        (k, st) given face ``face[j]`` pushed out, as far as the drawing stays the same and
        the box inside the grid."""
        live = torch.arange(len(progs), device=blocks.device)
        for _ in range(C.GRID_SIZE):
            if not len(live):
                break
            j = live % len(n)  # the part's program
            cand = progs[live].clone()
            m = torch.arange(len(live), device=blocks.device)
            row = cand[m, k[j], st[j]]
            for q in (0, 1):  # a face's edit: one or two (column, delta) pairs (a zero delta: none)
                row[m, slot[face[live], q]] += delta[face[live], q]
            inside = ((row[:, 1:4] >= -half) & (row[:, 1:4] + row[:, 4:7] <= half)).all(1)
            inside &= (row[:, 1:7] >= C.ARG_MIN).all(1) & (row[:, 1:7] <= C.ARG_MAX).all(1)
            cand[m, k[j], st[j]] = row
            same = inside.clone()
            if bool(inside.any()):
                same[inside] = _draws_as(cand[inside], drawn[b[j[inside]]], size=size)
            live, cand = live[same], cand[same]
            progs[live] = cand
        return progs

    every = base.clone()  # all faces in turn
    for f in range(len(faces)):
        every = push(every, torch.full((len(n),), f, dtype=torch.long, device=blocks.device))
    # each face alone, all faces at once
    each = push(base.repeat(len(faces), 1, 1, 1), torch.arange(len(faces), device=blocks.device).repeat_interleave(len(n)))
    grown = torch.cat([every, each])
    part = n.repeat(len(edits) + 1)
    moved = (grown != base[part]).flatten(1).any(1)
    # one candidate per distinct (program, part): all faces and one face often agree
    uniq = torch.unique(torch.cat([grown[moved].flatten(1), part[moved, None]], 1), dim=0)
    grown, part = uniq[:, :-1].reshape(-1, *blocks.shape[1:]), uniq[:, -1]
    swaps, of = _box_swaps(grown)
    # of the swaps, those of the grown part only (the others are other rewrites' work)
    other = (swaps != grown[of]).any(-1)  # (S, K, 3): rows changed
    mine = torch.zeros_like(other)
    mine[torch.arange(len(of), device=blocks.device), k[part[of]], st[part[of]]] = True
    only = ~(other & ~mine).flatten(1).any(1)
    swaps, of = swaps[only], of[only]
    return torch.cat([grown, swaps]), b[part[torch.cat([torch.arange(len(grown), device=blocks.device), of])]]


def _splits(blocks: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Every program of ``blocks`` (B, K, 3, 8) with room for a block, with one plain part
    that has a height (``C.VERTICAL_EXTENTS``) cut in two at every layer, one half keeping
    its statement ID and the other any draw ID, their other arguments kept (a seat and
    the base under it written as one thick base): (S, K, 3, 8) and their shape
    indices (S,)."""
    from img2prog.executor.refine import _id_mask

    dev = blocks.device
    tok = blocks[..., 0]
    plain = _id_mask(tok[..., 0], C.VERTICAL_EXTENTS) & (tok[..., 1] == C.ID_VACANT) & (blocks[..., 0, 4] >= 2)
    plain &= (tok[:, -1:, 0] == C.ID_VACANT)  # room for the second half
    b, k = plain.nonzero(as_tuple=True)
    if not len(b):
        return blocks[:0], b
    t = blocks[b, k, 0, 4]
    ids = torch.tensor(_PART_IDS, device=dev)
    # every (cut, new ID, which half, part) with the cut inside the part, in that order
    cut, new, low, part = (x.flatten() for x in torch.meshgrid(
        torch.arange(1, int(t.max()), device=dev), ids, torch.arange(2, device=dev),
        torch.arange(len(b), device=dev), indexing="ij"))
    ok = t[part] > cut
    cut, new, low, part = cut[ok], new[ok], low[ok], part[ok]
    bb, kk = b[part], k[part]
    row = blocks[bb, kk, 0]
    lower, upper = row.clone(), row.clone()
    lower[:, 4] = cut
    upper[:, 1] += cut
    upper[:, 4] -= cut
    upper[:, 0] = torch.where(low == 0, new, upper[:, 0])
    lower[:, 0] = torch.where(low == 1, new, lower[:, 0])
    prog = blocks[bb].clone()
    n = torch.arange(len(bb), device=dev)
    prog[n, kk, 0] = lower
    prog[n, -1] = 0
    prog[n, -1, 0] = upper
    return _mask_unused(prog), bb


def _back_merges(blocks: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Every program of ``blocks`` (B, K, 3, 8) with two plain backs of one a1 width
    and one a2 span, one starting below the other and ending below its top face,
    written as one back from the lower's bottom face to the upper's top face at the
    lower's a1 start, with every tilt the back refit tries (``C.BACK_REFIT``); the upper's
    block goes (a tilted back written as two, each tilted less: stream-35 chair 3861
    of the budget pair).  (S, K, 3, 8) and their shape indices (S,)."""
    from img2prog.executor.refine import _without

    dev = blocks.device
    first = blocks[:, :, 0]  # (B, K, 8)
    back = (first[..., 0] == C.ID_BACK) & (blocks[:, :, 1, 0] == C.ID_VACANT)

    def same(c):
        return first[:, :, None, c] == first[:, None, :, c]

    top = first[..., 1] + first[..., 4]
    pair = back[:, :, None] & back[:, None, :] & same(3) & same(5) & same(6)
    pair &= (first[:, :, None, 1] < first[:, None, :, 1]) & (top[:, :, None] < top[:, None, :])  # i below j
    b, i, j = pair.nonzero(as_tuple=True)
    if not len(b):
        return blocks[:0], b
    tilts = torch.arange(C.BACK_REFIT[2] + 1, device=dev)
    p, tilt = (x.flatten() for x in torch.meshgrid(torch.arange(len(b), device=dev), tilts, indexing="ij"))
    b, i, j = b[p], i[p], j[p]
    n = torch.arange(len(b), device=dev)
    prog = blocks[b].clone()
    prog[n, i, 0, 4] = top[b, j] - first[b, i, 1]
    prog[n, i, 0, 7] = tilt
    return _without(prog, n, j), b


def exact_share(programs: torch.Tensor, target: torch.Tensor, *, settled: bool = False,
                drawn_exact: torch.Tensor | None = None) -> torch.Tensor:
    """(M, K, 3, 8) programs and (M, N, N, N) bool targets -> (M,) float: for programs
    drawing the target exactly (``drawn_exact`` (M,) bool, if known already), the
    template prior's share of their canonical form (the programs themselves when
    ``settled``; :meth:`img2prog.data.prior.TemplatePrior.share`); 0 for the rest and
    for implausible ones."""
    from img2prog.data.prior import load_prior
    from img2prog.executor.refine import settle_programs
    from img2prog.executor.symbolic import execute
    from img2prog.metrics.shape import same_grids

    N = target.shape[-1]
    ok = same_grids(execute(programs, size=N), target) if drawn_exact is None else drawn_exact
    out = torch.zeros(len(programs), device=programs.device)
    if bool(ok.any()):
        canon = programs[ok] if settled else settle_programs(programs[ok], size=N)
        out[ok] = torch.from_numpy(load_prior().share(canon)).float().to(out.device)
    return out


ARG_SCALE = 8.0
"""Arguments enter the networks divided by this (values span about +-16)."""


def expected_args(arg_logits: torch.Tensor) -> torch.Tensor:
    """(..., ARG_BINS) argument logits -> (...) expected value (differentiable)."""
    values = torch.arange(C.ARG_MIN, C.ARG_MAX + 1, device=arg_logits.device, dtype=arg_logits.dtype)
    return arg_logits.softmax(-1) @ values


def arg_classes(args: torch.Tensor) -> torch.Tensor:
    """Integer argument values -> their class indices (clamped into ``ARG_MIN..ARG_MAX``)."""
    return (args.long() - C.ARG_MIN).clamp(0, C.ARG_BINS - 1)

def _mask_unused(blocks: torch.Tensor) -> torch.Tensor:
    blocks = blocks.clone()
    blocks[..., 1:] *= arg_mask(blocks[..., 0]).long()
    return blocks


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
