"""HistoryCache: the per-layer history state, built once per history window.

Two levels per history-reading mixer:
- `products`: per-frame tensors (frame axis 2) - K/V, per-frame (M, u), or GDN keys and
  gates. The context stream never mixes frames, so a frame's products depend on it alone.
- `states`: what a query reads - K/V (a view of the products), the (M, u) sum, window
  tiles, or the GDN (S, r) after the last frame.

`append` slides the window: it runs the context stream on the new frame only, drops the
oldest frame's products and re-derives the states exactly as a rebuild would (sum, re-tile,
or re-scan the stored products), so it costs at most one rebuild and equals one.
`fork(n)` makes a batch-n cache whose tensors are stride-0 views of a batch-1 cache: no
copy until a candidate appends its own frame, after which that layer's window is
materialised per candidate.
The cache also carries the history's camera: `fov_degrees`, (B,) degrees or None for the model's
configured one, which every warp of a query reads (`WorldModel.query_anchor`, `origin`, `hide_unseen`).
"""

from __future__ import annotations

import copy

import torch

from nwm_core.errors import RequestError


def tree_tensors(tree):
    """Every tensor in a nest of dicts, lists and tuples (None leaves skipped)."""
    if isinstance(tree, torch.Tensor):
        yield tree
    elif isinstance(tree, dict):
        for value in tree.values():
            yield from tree_tensors(value)
    elif isinstance(tree, (list, tuple)):
        for value in tree:
            yield from tree_tensors(value)


def _map(fn, tree):
    if isinstance(tree, dict):
        return {key: _map(fn, value) for key, value in tree.items()}
    if isinstance(tree, list):
        return [_map(fn, value) for value in tree]
    return None if tree is None else fn(tree)


def _nbytes(tree) -> int:
    """Bytes of distinct storage: a broadcast view or a view of a product is counted once."""
    storages = {t.untyped_storage().data_ptr(): t.untyped_storage().nbytes() for t in tree_tensors(tree)}
    return sum(storages.values())


def _expand(t: torch.Tensor, n: int) -> torch.Tensor:
    return t.expand(n, *t.shape[1:])


def check_fov(fov_degrees, batch: int) -> torch.Tensor | None:
    """`fov_degrees` as a float32 (batch,) or (1,) tensor of degrees in (0, 180), or None; a RequestError otherwise.

    A field of view that is NaN, out of range or of another batch would warp every query wrongly without a sound.
    """
    if fov_degrees is None:
        return None
    fov = torch.as_tensor(fov_degrees, dtype=torch.float32)
    if fov.ndim != 1 or fov.shape[0] not in (1, batch):
        raise RequestError(f"fov_degrees must have shape ({batch},) or (1,), got {tuple(fov.shape)}")
    if not (torch.isfinite(fov) & (fov > 0) & (fov < 180)).all():
        raise RequestError(f"fov_degrees must be finite degrees in (0, 180), got {fov.tolist()}")
    return fov


class HistoryCache:
    def __init__(self, model, last: torch.Tensor, anchor: torch.Tensor, products: list, states: list | None = None,
                 fov_degrees: torch.Tensor | None = None):
        self.model = model
        self.fov_degrees = check_fov(fov_degrees, anchor.shape[0])  # (B,) or (1,) degrees; None: the model's
        self.last = last  # (B, C, G, G): the last frame's latent, which `model.origin` turns per action
        self.anchor = anchor  # (B, P, D): embedding of the last frame, added to every target token
        self.products = products  # per block: [per mixer: dict of per-frame tensors, or None]
        self.states = states if states is not None else _map_mixers(model, products, lambda m, p: m.state(p))

    @classmethod
    def build(cls, model, history: torch.Tensor, fov_degrees: torch.Tensor | None = None) -> HistoryCache:
        last = history[:, -1].clone()  # its own storage: the cache must not pin the whole window
        fov = None if fov_degrees is None else torch.as_tensor(fov_degrees).to(last.device)
        return cls(model, last, model.anchor_tokens(last), _products(model, history), fov_degrees=fov)

    def with_fov(self, fov_degrees: torch.Tensor | None) -> HistoryCache:
        """A shallow copy whose queries warp by another camera's field of view (B,) or (1,); None: the model's."""
        other = copy.copy(self)
        fov = None if fov_degrees is None else torch.as_tensor(fov_degrees).to(self.last.device)
        other.fov_degrees = check_fov(fov, self.batch)
        return other

    @property
    def batch(self) -> int:
        return self.anchor.shape[0]

    @property
    def length(self) -> int:
        """H, the number of frames in the window."""
        return next(t.shape[2] for t in tree_tensors(self.products))

    def append(self, latent: torch.Tensor) -> HistoryCache:
        """Slide the window by one frame, latent (B', C, G, G); equals a rebuild of the new window.

        B' may equal the cache batch, or either may be 1 (a forked cache takes one predicted
        latent per candidate).
        """
        self.model.check_latents(latent, 4, "latent")
        if latent.shape[0] != self.batch and 1 not in (latent.shape[0], self.batch):
            raise RequestError(f"append got {latent.shape[0]} latents for a cache of batch {self.batch}")
        n = max(self.batch, latent.shape[0])
        new = _products(self.model, latent[:, None])

        def slide(old: dict, fresh: dict) -> dict:
            return {key: torch.cat([_expand(old[key][:, :, 1:], n), _expand(fresh[key], n)], 2) for key in old}

        self.products = [
            [None if old is None else slide(old, fresh) for old, fresh in zip(block_old, block_new)]
            for block_old, block_new in zip(self.products, new)
        ]
        self.states = _map_mixers(self.model, self.products, lambda m, p: m.state(p))
        self.last = _expand(latent, n)
        self.anchor = _expand(self.model.anchor_tokens(latent), n)
        return self

    def fork(self, n: int) -> HistoryCache:
        """n per-candidate caches as stride-0 views of this batch-1 cache (shared storage)."""
        if self.batch != 1:
            raise RequestError(f"fork needs a cache of batch 1, this one has batch {self.batch}")
        def expand(tree):
            return _map(lambda t: _expand(t, n), tree)

        return HistoryCache(self.model, _expand(self.last, n), _expand(self.anchor, n), expand(self.products),
                            expand(self.states), self.fov_degrees)

    def nbytes(self) -> int:
        """Bytes that queries read: the last latent, the anchor and every layer's state.

        For Cached-Linear this does not depend on H (its (M, u) sums have a fixed size). The
        per-frame products kept only to slide the window are counted by `window_nbytes()`.
        """
        return _nbytes([self.last, self.anchor, self.states])

    def window_nbytes(self) -> int:
        """Bytes of the per-frame products kept for `append` beyond what the states share."""
        return _nbytes([self.last, self.anchor, self.states, self.products]) - self.nbytes()


def _per_mixer(model, fn) -> list:
    """fn(i, j, mixer) for every history mixer (`WorldModel.history_mixers`, the one walk of the layers),
    None for the others, nested per block and mixer as `AdaBlock.forward` takes its states."""
    nested = [[None] * len(block.mixers) for block in model.blocks]
    for i, j, mixer in model.history_mixers():
        nested[i][j] = fn(i, j, mixer)
    return nested


def _products(model, frames: torch.Tensor) -> list:
    """Per block, per mixer: the per-frame products of `frames` (B, F, C, G, G), None if it reads no history."""
    ctx = model.context(frames)
    return _per_mixer(model, lambda i, j, mixer: mixer.products(ctx))


def _map_mixers(model, products: list, fn) -> list:
    return _per_mixer(model, lambda i, j, mixer: fn(mixer, products[i][j]))
