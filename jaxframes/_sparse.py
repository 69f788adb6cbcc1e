"""Sparse Cholesky factorisation of block-sparse symmetric positive-definite matrices.

The matrix has one block row and column per variable (a width each) and a nonzero block for
every pair of variables that some factor reads together. `analyse` works on that pattern once,
on the host: a fill-reducing order of the variables by nested dissection (George 1973; the
separators are level sets of a breadth-first search, George and Liu 1981, ch. 8, or a cut
between the lower and upper half of the variables' numbers where that separates with fewer,
and the small pieces are ordered by minimum degree; a small pattern also tries larger pieces
and the whole graph by minimum degree and keeps the order whose fronts cost least), the
elimination tree and the structure of the factor (Liu 1990), supernodes (consecutive columns
whose structures nest, eliminated together) and the index maps below. `factorise` and `solve`
then run under `jit`, `vmap` and `grad`: the multifrontal method (Duff and Reid 1983; Liu
1992), one level of the supernodal elimination tree at a time, with every front of a level
padded to one size so that the level is one batched Cholesky, one batched triangular solve
and one batched product.

All fronts live in one flat buffer. The front of a supernode is dense and symmetric: its
eliminated unknowns first, padded to the level's width (padding gets a unit diagonal), then
the unknowns it updates, padded too. The caller adds the matrix's entries into the buffer at
`entries` (each entry lands in exactly one front: that of the earlier-eliminated of its two
variables); each level then adds its fronts' Schur complements into their parents' fronts.
"""

from __future__ import annotations

import collections
import dataclasses
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["Pattern", "Shape", "analyse", "assemble", "factorise", "solve"]

# Pieces of the nested dissection of at most this many variables are ordered by minimum degree.
_LEAF = 16
# Supernode amalgamation: the most explicit zeros a join may add, as a share of the joined
# factor's entries, and the width up to which supernodes always join.
_ZEROS = 0.4
_SMALL = 36
# Front batches: the most padded work as a share of the fronts' own, and the flops of padding
# always allowed (a batch costs a few kernel launches whatever its size).
_PADDING = 2.0
_SLACK = 1e6
# Patterns of at most this many variables also try minimum-degree pieces of 4 `_LEAF` and the
# whole graph by minimum degree, and keep the order whose fronts cost least (`_Fronts.cost`):
# nested dissection's separators are poor on short chains with loop closures.
_TRY_LEAVES = 1000
# The cost of a front batch's kernel launches, in flops (a few microseconds; fitted to chain
# graphs of 100 and 200 poses, benchmarks/NOTES.md "least squares").
_LAUNCH = 5e4


@dataclasses.dataclass(frozen=True)
class Shape:
    """The static sizes of a pattern (hashable, for `jit`).

    Attributes:
      size: the number of unknowns (the summed widths).
      buffer: the length of the flat front buffer (a sink of `window` entries follows it).
      window: the greatest common divisor of the variables' widths: the entries of a variable's
        columns are contiguous in every front, so the Schur complements are added in windows
        of this many entries (XLA CPU's scatter costs per index, not per entry).
      levels: per level of the supernodal elimination tree, from the leaves up,
        `(fronts, eliminated, remaining, offset)`: the number of fronts, their padded numbers
        of eliminated and updated unknowns, and where the level starts in the buffer.
    """

    size: int
    buffer: int
    window: int
    levels: tuple[tuple[int, int, int, int], ...]


@dataclasses.dataclass(frozen=True)
class Pattern:
    """The host-side analysis of a pattern (`analyse`).

    Attributes:
      shape: the static `Shape`.
      index: the int32 index arrays, a pytree for `factorise` / `solve` / `assemble`:
        "position" (size,): the place of each unknown in the triangular solves' vector, which
        holds each batch's eliminated unknowns side by side, padded to the batch's width (the
        unknowns in elimination order, with gaps), then a zero sink;
        "diagonal" (size,): the buffer entry of each unknown's diagonal;
        "padding" (p,): the buffer entries of the padded diagonals;
        "entries": per group, (m, D, D / w) the buffer entry of each window of `w` entries of
        its (D x D) blocks, w = `Shape.window`;
        "levels": per level, "remaining" (fronts, r) the places of each front's updated
        unknowns (the sink for padding), "update" (fronts, r, r / w) the buffer entry in the
        parent's front of each entry of the Schur complement (`buffer` for padding).
      order: the variables in elimination order.
      factor_entries: the number of entries of the supernodal factor (unpadded, both
        triangles of each front counted once).
    """

    shape: Shape
    index: dict
    order: np.ndarray
    factor_entries: int


def analyse(
    widths: np.ndarray | Sequence[int],
    groups: Sequence[np.ndarray],
    group_widths: Sequence[Sequence[int]],
) -> Pattern:
    """Analyses a block pattern on the host.

    Args:
      widths: (n,) the width of each variable (its number of unknowns, in this order).
      groups: per group of factors, an (m, k) integer array: the variables each factor reads.
        The unknowns of the group's (D x D) blocks are those of its variables side by side.
      group_widths: per group, the k widths of its variables (D their sum).

    Returns:
      The `Pattern`.

    Raises:
      OverflowError: if the fronts would take 2^32 entries or more.
    """
    var_width = np.asarray(widths, np.int64)
    n = var_width.shape[0]
    arguments = [np.asarray(w, np.int64) for w in group_widths]
    reads = [
        np.asarray(g, np.int64).reshape(-1, len(w)) for g, w in zip(groups, arguments, strict=True)
    ]
    neighbours = _neighbours(n, reads)
    # Small patterns try larger minimum-degree pieces too, the whole graph at the last.
    leaves = [_LEAF] if n > _TRY_LEAVES else sorted({min(k, n) for k in (_LEAF, 4 * _LEAF, n)})
    plans = [
        _Fronts.of(neighbours, _nested_dissection(neighbours, leaf), var_width) for leaf in leaves
    ]
    plan = min(plans, key=lambda p: p.cost)
    order, rank, width = plan.order, plan.rank, plan.width
    supernodes, rows, snode, sparent = plan.supernodes, plan.rows, plan.snode, plan.sparent
    eliminated, remaining = plan.eliminated, plan.remaining
    batches, members_of, slot, offset = plan.batches, plan.members_of, plan.slot, plan.buffer
    count = len(supernodes)
    window = int(np.gcd.reduce(var_width)) if n else 1
    if offset + window >= 2**32:
        raise OverflowError(
            f"the sparse factorisation's fronts would take {offset} entries, more than its "
            "32-bit indices address"
        )
    shape = Shape(size=int(var_width.sum()), buffer=offset, window=window, levels=tuple(batches))
    batch = np.empty(count, np.int64)
    for j, members in members_of:
        batch[members] = j
    side = np.array([batches[j][1] + batches[j][2] for j in batch], np.int64)
    base = np.array([batches[j][3] for j in batch], np.int64) + slot * side**2

    # The local start of each (supernode, variable) of a front, looked up by sorted keys.
    keys, starts = [], []
    for s, ((first, last), r) in enumerate(zip(supernodes, rows, strict=True)):
        cols = np.arange(first, last + 1)
        keys.append(s * n + cols)
        starts.append(np.concatenate([[0], np.cumsum(width[cols])[:-1]]))
        if r:
            keys.append(s * n + np.asarray(r))
            starts.append(batches[batch[s]][1] + np.concatenate([[0], np.cumsum(width[r])[:-1]]))
    keys_sorted = np.concatenate(keys) if keys else np.zeros(0, np.int64)
    starts_sorted = np.concatenate(starts) if starts else np.zeros(0, np.int64)

    def local(s, r):
        return starts_sorted[np.searchsorted(keys_sorted, s * n + r)]

    # The solve's vector: each batch's eliminated unknowns side by side, padded to the
    # batch's width (as in its fronts), so that a batch reads and writes them as one slice.
    z_start = np.asarray(_solve_starts(batches), np.int64)
    new_start = np.concatenate([[0], np.cumsum(width)[:-1]])  # by rank
    first_rank = np.array([first for first, _ in supernodes], np.int64)
    k_of = np.array([batches[j][1] for j in batch], np.int64)
    # By rank: the place of the variable's first unknown.
    place = z_start[batch[snode]] + (slot * k_of)[snode] + new_start - new_start[first_rank[snode]]
    first_unknown = np.concatenate([[0], np.cumsum(var_width)[:-1]])  # by variable
    unknown_var = np.repeat(np.arange(n), var_width)
    unknown_sub = np.arange(shape.size) - first_unknown[unknown_var]
    unknown_rank = rank[unknown_var]
    position = place[unknown_rank] + unknown_sub
    owner = snode[unknown_rank]
    at = local(owner, unknown_rank) + unknown_sub
    diagonal = base[owner] + at * side[owner] + at

    padding = []
    for s in range(count):
        k = batches[batch[s]][1]
        pad = np.arange(eliminated[s], k)
        padding.append(base[s] + pad * side[s] + pad)
    padding = np.concatenate(padding) if padding else np.zeros(0, np.int64)

    entries = []
    for g, w in zip(reads, arguments, strict=True):
        g_rank = rank[g]
        blocks = []
        for a in range(g.shape[1]):
            row = []
            for b in range(g.shape[1]):
                o = snode[np.minimum(g_rank[:, a], g_rank[:, b])]
                la = local(o, g_rank[:, a])[:, None] + np.arange(w[a])
                lb = local(o, g_rank[:, b])[:, None] + np.arange(0, w[b], window)
                o_base, o_side = base[o][:, None, None], side[o][:, None, None]
                row.append(o_base + la[:, :, None] * o_side + lb[:, None, :])
            blocks.append(np.concatenate(row, axis=2))
        entries.append(np.concatenate(blocks, axis=1).astype(np.uint32))

    def unknowns(ranks, pad_to):
        out = _expand(place[ranks], width[ranks])
        return np.pad(out, (0, pad_to - len(out)), constant_values=z_start[-1])

    level_index = []
    for (fronts, k, r, _), (_, members) in zip(batches, members_of, strict=True):
        rem = np.stack([unknowns(np.asarray(rows[s], np.int64), r) for s in members])
        update = np.full((fronts, r, r // window), shape.buffer, np.int64)
        for b, s in enumerate(members):
            if not rows[s]:
                continue
            p = sparent[s]
            r_s = np.asarray(rows[s])
            at = _expand(local(np.full(len(r_s), p), r_s), width[r_s])
            q = len(at)
            update[b, :q, : q // window] = base[p] + at[:, None] * side[p] + at[None, ::window]
        level_index.append({"remaining": rem.astype(np.uint32), "update": update.astype(np.uint32)})
    index = {
        "position": position.astype(np.uint32),
        "diagonal": diagonal.astype(np.uint32),
        "padding": padding.astype(np.uint32),
        "entries": tuple(entries),
        "levels": tuple(level_index),
    }
    factor_entries = int(sum(e * e + e * r for e, r in zip(eliminated, remaining, strict=True)))
    return Pattern(shape=shape, index=index, order=order, factor_entries=factor_entries)


def _solve_starts(levels) -> list[int]:
    """Where each batch's eliminated unknowns start in the triangular solves' vector, and its
    length before the sink: the batches' `fronts * k` side by side."""
    return np.cumsum([0] + [fronts * k for fronts, k, *_ in levels]).tolist()


@dataclasses.dataclass(frozen=True)
class _Fronts:
    """The fronts of one elimination order: the supernodes (by rank), the rows below each,
    their parents, the batches `(fronts, k, r, offset)` of each level with their members and
    each supernode's slot in its batch, and the buffer's length."""

    order: np.ndarray
    rank: np.ndarray
    width: np.ndarray  # by rank
    supernodes: list[tuple[int, int]]
    rows: list[list[int]]
    snode: np.ndarray
    sparent: np.ndarray
    eliminated: np.ndarray
    remaining: np.ndarray
    batches: list[tuple[int, int, int, int]]
    members_of: list[tuple[int, np.ndarray]]
    slot: np.ndarray
    buffer: int

    @classmethod
    def of(cls, neighbours, order: np.ndarray, var_width: np.ndarray) -> _Fronts:
        n = len(order)
        rank = np.empty(n, np.int64)
        rank[order] = np.arange(n)
        parent, structure = _elimination_tree(neighbours, order, rank)
        width = var_width[order]
        supernodes, rows = _supernodes(parent, structure, width)
        # Supernodes in order of their first column are in topological order (children first).
        count = len(supernodes)
        snode = np.empty(n, np.int64)
        for s, (first, last) in enumerate(supernodes):
            snode[first : last + 1] = s
        sparent = np.array([snode[r[0]] if r else -1 for r in rows], np.int64)
        level = np.zeros(count, np.int64)
        for s in range(count):
            if sparent[s] >= 0:
                level[sparent[s]] = max(level[sparent[s]], level[s] + 1)
        eliminated = np.array([width[a : b + 1].sum() for a, b in supernodes], np.int64)
        remaining = np.array([width[r].sum() if r else 0 for r in rows], np.int64)
        # Batches: the fronts of a level grouped by size, padded to the largest of their group.
        batches, members_of, slot, offset = [], [], np.empty(count, np.int64), 0
        for lv in range(int(level.max()) + 1 if count else 0):
            for members in _batches(np.flatnonzero(level == lv), eliminated, remaining):
                slot[members] = np.arange(len(members))
                k, r = int(eliminated[members].max()), int(remaining[members].max())
                members_of.append((len(batches), members))
                batches.append((len(members), k, r, offset))
                offset += len(members) * (k + r) ** 2
        fields = (rank, width, supernodes, rows, snode, sparent, eliminated, remaining)
        return cls(order, *fields, batches, members_of, slot, offset)

    @property
    def flops(self) -> float:
        """The flops of a factorisation, padding included."""
        return sum(fronts * _work(k, r) for fronts, k, r, _ in self.batches)

    @property
    def cost(self) -> float:
        """The estimated time of a factorisation, in flops: the padded fronts' flops, their
        entries (each written and read about once, a float64's 8 bytes at about a flop per
        byte) and each batch's kernel launches (`_LAUNCH`)."""
        return self.flops + 8 * self.buffer + _LAUNCH * len(self.batches)


def _expand(starts: np.ndarray, widths: np.ndarray) -> np.ndarray:
    """The unknowns `start, ..., start + width - 1` of each (start, width), concatenated."""
    total = int(np.sum(widths))
    within = np.arange(total) - np.repeat(np.cumsum(widths) - widths, widths)
    return np.repeat(starts, widths) + within


def _neighbours(n: int, groups: Sequence[np.ndarray]) -> list[set[int]]:
    neighbours: list[set[int]] = [set() for _ in range(n)]
    for g in groups:
        for a in range(g.shape[1]):
            for b in range(g.shape[1]):
                if a != b:
                    for u, v in zip(g[:, a].tolist(), g[:, b].tolist(), strict=True):
                        if u != v:
                            neighbours[u].add(v)
    return neighbours


def _nested_dissection(neighbours: list[set[int]], leaf: int = _LEAF) -> np.ndarray:
    """An elimination order: each connected piece split by a separator (`_separator`), the two
    sides ordered first (recursively) and the separator last; pieces of at most `leaf`
    variables by minimum degree."""
    order: list[int] = []
    inside = np.zeros(len(neighbours), bool)
    pending: list[list[int] | tuple[int, ...]] = [list(range(len(neighbours)))]
    # Pieces are taken from a stack and expanded into (side, side, separator); a separator is
    # recorded by a marker so that it is emitted after both of its sides.
    while pending:
        item = pending.pop()
        if isinstance(item, tuple):  # a finished separator
            order.extend(item)
            continue
        inside[item] = True
        for piece in _components(neighbours, item, inside):
            if len(piece) <= leaf:
                order.extend(_minimum_degree(neighbours, piece, inside))
                continue
            split = _separator(neighbours, piece, inside)
            if split is None:
                order.extend(_minimum_degree(neighbours, piece, inside))
                continue
            a, b, separator = split
            pending.append(tuple(separator))
            pending.append(b)
            pending.append(a)
        inside[item] = False
    return np.asarray(order, np.int64)


def _components(neighbours, nodes, inside) -> list[list[int]]:
    seen, pieces = set(), []
    for root in nodes:
        if root in seen:
            continue
        seen.add(root)
        piece, queue = [], collections.deque([root])
        while queue:
            u = queue.popleft()
            piece.append(u)
            for v in neighbours[u]:
                if inside[v] and v not in seen:
                    seen.add(v)
                    queue.append(v)
        pieces.append(piece)
    return pieces


def _levels(neighbours, root, inside) -> list[list[int]]:
    """The breadth-first level sets from `root` within the nodes marked `inside`."""
    levels, seen = [[root]], {root}
    while True:
        nxt = []
        for u in levels[-1]:
            for v in neighbours[u]:
                if inside[v] and v not in seen:
                    seen.add(v)
                    nxt.append(v)
        if not nxt:
            return levels
        levels.append(nxt)


def _separator(neighbours, piece, inside):
    """`(a, b, separator)` of a connected piece from the level sets of a breadth-first search
    from a pseudo-peripheral node (Gibbs, Poole and Stockmeyer 1976), or None if it has fewer
    than three levels. Of the levels that leave at least 30 % of the piece on each side, the
    smallest separates; only its nodes with a neighbour in the next level are kept. The cut
    between the halves of the variables' numbers (`_number_cut`) is taken instead where its
    separator is smaller."""

    def degree(u):
        return sum(1 for v in neighbours[u] if inside[v])

    root = min(piece, key=degree)
    levels = _levels(neighbours, root, inside)
    for _ in range(4):
        candidate = min(levels[-1], key=degree)
        more = _levels(neighbours, candidate, inside)
        if len(more) <= len(levels):
            break
        root, levels = candidate, more
    if len(levels) < 3:
        return None
    sizes = np.array([len(lv) for lv in levels])
    before = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    after = len(piece) - before - sizes
    balance = np.minimum(before, after)
    options = [k for k in range(1, len(levels) - 1) if balance[k] >= 0.3 * len(piece)]
    if not options:
        options = [int(np.argmax(balance))]
    k = min(options, key=lambda k: (sizes[k], -balance[k]))
    nxt = set(levels[k + 1])
    separator = [u for u in levels[k] if any(v in nxt for v in neighbours[u])]
    rest = [u for u in levels[k] if not any(v in nxt for v in neighbours[u])]
    a = [u for lv in levels[:k] for u in lv] + rest
    b = [u for lv in levels[k + 1 :] for u in lv]
    by_number = _number_cut(neighbours, piece, inside)
    if len(by_number[2]) < len(separator):
        return by_number
    return a, b, separator


def _number_cut(neighbours, piece, inside):
    """`(a, b, separator)` of a piece cut between the lower and the upper half of its variable
    numbers, the separator the smaller of the two sets of endpoints of the edges that cross.
    Pose graphs are numbered along their trajectory: a chain whose loop closures skip ahead
    spreads every level set of a breadth-first search along the whole chain, while the cut
    crosses only the edges that span it."""
    ordered = sorted(piece)
    low, high = ordered[: len(ordered) // 2], ordered[len(ordered) // 2 :]
    lower = set(low)
    low_ends = {u for u in low if any(inside[v] and v not in lower for v in neighbours[u])}
    high_ends = {v for v in high if any(u in lower for u in neighbours[v])}
    separator = low_ends if len(low_ends) <= len(high_ends) else high_ends
    a = [u for u in low if u not in separator]
    b = [u for u in high if u not in separator]
    return a, b, sorted(separator)


def _minimum_degree(neighbours, piece, inside) -> list[int]:
    """Minimum-degree order of a small piece (exact elimination graph; ties by number)."""
    members = set(piece)
    graph = {u: {v for v in neighbours[u] if v in members} for u in piece}
    order = []
    while graph:
        u = min(graph, key=lambda w: (len(graph[w]), w))
        around = graph.pop(u)
        for v in around:
            graph[v].discard(u)
            graph[v] |= around - {v}
        order.append(u)
    return order


def _elimination_tree(neighbours, order, rank):
    """The parent (by rank, -1 for a root) and the set of later ranks below the diagonal of
    each column of the factor, in elimination order (Liu 1990)."""
    n = len(order)
    parent = np.full(n, -1, np.int64)
    children: list[list[int]] = [[] for _ in range(n)]
    structure: list[set[int]] = [set() for _ in range(n)]
    for r, v in enumerate(order.tolist()):
        s = {int(rank[u]) for u in neighbours[v] if rank[u] > r}
        for c in children[r]:
            s |= structure[c]
        s.discard(r)
        structure[r] = s
        if s:
            p = min(s)
            parent[r] = p
            children[p].append(r)
    return parent, structure


def _supernodes(parent, structure, width) -> tuple[list[tuple[int, int]], list[list[int]]]:
    """Supernodes `(first, last)` by rank and the ranks below them, amalgamated (Ashcraft and
    Grimes 1989): a supernode joins the one that follows it when that is its parent and the
    explicit zeros this adds stay under `_ZEROS` of the joined front's factor, or the joined
    supernode is at most `_SMALL` unknowns wide."""
    out: list[tuple[int, int]] = []
    rows: list[set[int]] = []
    zeros: list[int] = []
    for r in range(len(parent)):
        below = structure[r]
        if out and parent[out[-1][1]] == r:
            first, last = out[-1]
            k_child = int(width[first : last + 1].sum())
            k, rest = k_child + int(width[r]), int(width[list(below)].sum()) if below else 0
            # The child's columns gain the rows of the new front that they do not have.
            child_rows = int(width[list(rows[-1])].sum())
            added = zeros[-1] + k_child * (int(width[r]) + rest - child_rows)
            entries = k * (k + 1) // 2 + k * rest
            if added <= _ZEROS * entries or k <= _SMALL:
                out[-1], rows[-1], zeros[-1] = (first, r), set(below), added
                continue
        out.append((r, r))
        rows.append(set(below))
        zeros.append(0)
    return out, [sorted(x) for x in rows]


def _work(k, r) -> float:
    """The flops of a front: a Cholesky of its k eliminated unknowns, the solve for the r rows
    below them and the Schur complement of those."""
    return k**3 / 3 + k * k * r + k * r * r


def _batches(members: np.ndarray, eliminated: np.ndarray, remaining: np.ndarray) -> list:
    """The fronts of one level split into groups padded to one size: by decreasing size, a
    front joins the current group while padding keeps the group's work within `_PADDING` of
    its fronts' own (or adds less than `_SLACK` flops)."""

    order = members[np.argsort(-(eliminated[members] + remaining[members]), kind="stable")]
    groups, current = [], []
    for s in order.tolist():
        trial = current + [s]
        k, r = eliminated[trial].max(), remaining[trial].max()
        own = sum(_work(eliminated[t], remaining[t]) for t in trial)
        padded = len(trial) * _work(k, r)
        if current and padded > _PADDING * own + _SLACK:
            groups.append(np.asarray(current))
            trial = [s]
        current = trial
    if current:
        groups.append(np.asarray(current))
    return groups


def _add_windows(buffer: jax.Array, starts: jax.Array, values: jax.Array) -> jax.Array:
    """`buffer[starts[...] + t] += values[..., t]` for t < w, values (..., w), in bounds."""
    numbers = jax.lax.ScatterDimensionNumbers(
        update_window_dims=(values.ndim - 1,),
        inserted_window_dims=(),
        scatter_dims_to_operand_dims=(0,),
    )
    return jax.lax.scatter_add(
        buffer,
        starts[..., None],
        values,
        numbers,
        mode=jax.lax.GatherScatterMode.PROMISE_IN_BOUNDS,
    )


def _get(x: jax.Array, i: jax.Array) -> jax.Array:
    # Indices are unsigned and in bounds (padding reads the zero sink at the end), so no
    # wrapping of negative indices or masking of out-of-bounds ones is generated.
    return x.at[i].get(mode="promise_in_bounds")


def assemble(pattern_shape: Shape, index: dict, blocks: Sequence[jax.Array]) -> jax.Array:
    """The flat front buffer holding the matrix: the (m, D, D) blocks of each group summed
    into their entries, and the padded diagonals set to one. Its last entry is a sink that
    padding writes zeros to."""
    dtype = blocks[0].dtype
    w = pattern_shape.window
    buffer = jnp.zeros((pattern_shape.buffer + w,), dtype)
    for block, entries in zip(blocks, index["entries"], strict=True):
        buffer = _add_windows(buffer, entries, block.reshape(*entries.shape, w))
    return buffer.at[index["padding"]].set(1, mode="promise_in_bounds")


def factorise(pattern_shape: Shape, index: dict, buffer: jax.Array):
    """The supernodal Cholesky factor of the assembled buffer: per batch of fronts, `(L11,
    L21)` of shapes (fronts, k, k) and (fronts, r, k), `front = [[L11, 0], [L21, I]] [[L11^T,
    L21^T], [0, S]]` with S the Schur complement added into the parent's front."""
    factor, w = [], pattern_shape.window
    for (fronts, k, r, offset), level in zip(pattern_shape.levels, index["levels"], strict=True):
        side = k + r
        front = buffer[offset : offset + fronts * side * side].reshape(fronts, side, side)
        L11 = jax.lax.linalg.cholesky(front[:, :k, :k], symmetrize_input=False)
        if r:
            L21 = jax.lax.linalg.triangular_solve(
                L11, front[:, k:, :k], left_side=False, lower=True, transpose_a=True
            )
            schur = front[:, k:, k:] - jnp.einsum("bik,bjk->bij", L21, L21)
            buffer = _add_windows(buffer, level["update"], schur.reshape(fronts, r, r // w, w))
        else:
            L21 = jnp.zeros((fronts, 0, k), buffer.dtype)
        factor.append((L11, L21))
    return tuple(factor)


def solve(pattern_shape: Shape, index: dict, factor, rhs: jax.Array) -> jax.Array:
    """`x` with `A x = rhs` from `factorise`'s factor of A; rhs (size,) in the unknowns' order."""
    # Each batch's eliminated unknowns are one slice of `z` (its fronts' widths side by side),
    # the unknowns they update are gathered from and scattered to the slices of later batches.
    levels = pattern_shape.levels
    starts = _solve_starts(levels)
    z = jnp.zeros((starts[-1] + 1,), rhs.dtype)
    z = z.at[index["position"]].set(rhs, mode="promise_in_bounds")
    batches = list(zip(factor, index["levels"], levels, starts[:-1], strict=True))
    for (L11, L21), level, (fronts, k, _, _), start in batches:
        rows = level["remaining"]
        b = z[start : start + fronts * k].reshape(fronts, k, 1)
        y = jax.lax.linalg.triangular_solve(L11, b, left_side=True, lower=True)[..., 0]
        z = jax.lax.dynamic_update_slice(z, y.reshape(-1), (start,))
        if rows.shape[1]:
            z = z.at[rows].add(-jnp.einsum("brk,bk->br", L21, y), mode="promise_in_bounds")
    for (L11, L21), level, (fronts, k, _, _), start in batches[::-1]:
        rows = level["remaining"]
        b = z[start : start + fronts * k].reshape(fronts, k)
        if rows.shape[1]:
            b = b - jnp.einsum("brk,br->bk", L21, _get(z, rows))
        x = jax.lax.linalg.triangular_solve(
            L11, b[..., None], left_side=True, lower=True, transpose_a=True
        )[..., 0]
        z = jax.lax.dynamic_update_slice(z, x.reshape(-1), (start,))
    return _get(z, index["position"])
