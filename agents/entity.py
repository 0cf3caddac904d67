"""Entity networks (``TrainConfig.arch`` entity): an observation read as a set of tokens, not one flat vector.

A robot's observation row (``weldcell.observations``) is already a list of
entities: itself, every arc, every other robot's slot and every obstacle's
slot. Here each entity is a token: one small encoder per kind (the same
weights for all 8 arcs of a cell, so what the actor learns about one arc
holds for the others), then one attention readout whose query is the robot
itself, over every token it can see (a neighbour or obstacle slot outside
the sensing radius is masked out, as its ``visible`` flag says), then the
paper's MLP widths (``actor_hidden``, ``critic_hidden``) on the robot and
the pooled tokens. Nothing in the weights depends on the number of robots,
arcs or obstacles; only :class:`Layout`, which says where each block sits
in a row, does.

The weights are shared by every robot (as ``share_weights``): one actor and
one critic per twin head, the robots' rows folded into the batch. The critic
encodes the cell once per sample, in the cell's frame (the learner leaves
its input in index order, ``MADDPG.joint``), from every robot's own block:

- a token per robot: its own 6 numbers, its action, and the end of the seam
  it welds now (so the critic sees who welds what);
- a token per arc: its ends, welded, and being welded;
- a token per obstacle that some robot senses (one no robot senses is masked);

and Q_i is robot i's token reading all of them, so every robot's critic
shares one encoding and robot i's own token tells Q_i which robot it is.

Set-valued inputs make the outputs independent of the order of the arcs,
the obstacles and (for the critic) the other robots, which the tests check.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property

import torch
from torch import nn
from torch.nn import functional as F

from weldcell.observations import (ARC_SIZE, ARC_WELDED, ARC_WELDED_BY_ME, NEIGHBOUR_SIZE, OBSTACLE_SIZE, SELF_SIZE, observation_layout,
                                   observation_size)


@dataclass(frozen=True)
class Layout:
    """Where the blocks of one observation row sit, for n robots, m arcs and k obstacles.

    ``padded``: rows of a training distribution of sizes (``weldcell train --scene random:2-4,2-8,0-4``).
    Each cell's rows are written into this, the range's largest size, and end in m + n presence flags:
    which arc slots and which robots the cell has (:func:`agents.sizes.pad_rows`). A slot or a robot a
    cell lacks is masked out of every readout, so a padded row acts as the cell's own row would.
    """

    n_robots: int
    n_arcs: int
    n_obstacles: int
    padded: bool = False

    @property
    def row_size(self) -> int:
        """Numbers in one row: the observation, and with ``padded`` the m + n presence flags after it."""
        return observation_size(self.n_robots, self.n_arcs, self.n_obstacles) + (self.n_arcs + self.n_robots if self.padded else 0)

    def presence(self, rows: torch.Tensor) -> tuple[torch.Tensor | None, torch.Tensor | None]:
        """Rows (..., row_size) -> which arcs (..., m) and which robots (..., n) the cell has; None, None
        for rows of one cell's own size (everything is there)."""
        if not self.padded:
            return None, None
        m, n = self.n_arcs, self.n_robots
        tail = rows[..., -(m + n):] > 0.5
        return tail[..., :m], tail[..., m:]

    @classmethod
    def of(cls, n_robots: int, obs_dim: int, n_arcs: int, padded: bool = False) -> Layout:
        """The layout of rows of width ``obs_dim``; the obstacles are what is left after the robots and arcs."""
        rest = obs_dim - observation_size(n_robots, n_arcs, 0) - (n_arcs + n_robots if padded else 0)
        if n_robots < 2 or n_arcs < 1 or rest < 0 or rest % OBSTACLE_SIZE:
            raise ValueError(f"observations of size {obs_dim} are not weldcell rows of {n_robots} robots and {n_arcs} arcs "
                             f"(6 + 7 m + 6 (n - 1) + 4 k numbers, weldcell.observations{', then m + n presence flags' if padded else ''})")
        return cls(n_robots, n_arcs, rest // OBSTACLE_SIZE, padded)

    @cached_property
    def _blocks(self) -> dict[str, slice]:
        return observation_layout(self.n_robots, self.n_arcs, self.n_obstacles)

    def split(self, rows: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """(..., obs_dim) -> self (..., 6), arcs (..., m, 7), neighbours (..., n-1, 6), obstacles (..., k, 4)."""
        b = self._blocks
        return (rows[..., b["self"]], rows[..., b["arcs"]].unflatten(-1, (self.n_arcs, ARC_SIZE)),
                rows[..., b["neighbours"]].unflatten(-1, (self.n_robots - 1, NEIGHBOUR_SIZE)),
                rows[..., b["obstacles"]].unflatten(-1, (self.n_obstacles, OBSTACLE_SIZE)))


def _mlp(widths: Sequence[int]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for a, b in zip(widths, widths[1:]):
        layers += [nn.Linear(a, b), nn.ReLU(inplace=True)]
    return nn.Sequential(*layers[:-1])  # a linear output


class Readout(nn.Module):
    """Multi-head attention of the robots' encodings over a set of encoded tokens.

    Standard dot-product attention, score_h(q, t) = (W_q^h q) . (W_k^h t) / sqrt(d_h) and value W_v (the
    heads' weighted sums of the tokens), computed in an order that suits one query or a few over some 16
    tokens on a CPU: the query is carried through the key weights first (u_h = W_k^h' W_q^h q; the key's
    bias adds the same to every token's score and is left out), so the scores and the pooling are two
    batched products of the token matrix, and the value weights act once on the pooled sums. The naive
    order (keys of every token, products with one query) measured several times slower: its batched
    products have an inner size of 1 in the backward pass.
    """

    def __init__(self, width: int, heads: int) -> None:
        super().__init__()
        self.heads, self.head_width = heads, width // heads
        self.query = nn.Linear(width, width)
        bound = 1.0 / width ** 0.5  # as nn.Linear(width, width) would draw its weight
        self.key = nn.Parameter(torch.empty(heads, self.head_width, width).uniform_(-bound, bound))
        self.value = nn.Linear(heads * width, width)

    def forward(self, me: torch.Tensor, tokens: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """me (..., Q, w), tokens (..., T, w), mask (..., T) -> (..., Q, w)."""
        *lead, q_n, w = me.shape
        t, h = tokens.shape[-2], self.heads
        q = self.query(me).reshape(-1, h, self.head_width).transpose(0, 1)  # (h, R Q, w/h)
        u = torch.bmm(q, self.key).transpose(0, 1).reshape(-1, q_n * h, w)  # (R, Q h, w): queries through the keys
        flat = tokens.reshape(-1, t, w)
        scores = torch.bmm(flat, u.transpose(1, 2)) * self.head_width ** -0.5  # (R, T, Q h)
        scores = scores.masked_fill(~mask.reshape(-1, t, 1), float("-inf"))
        pooled = torch.bmm(scores.softmax(dim=1).transpose(1, 2), flat)  # (R, Q h, w): each head's mean token
        return self.value(pooled.view(*lead, q_n, h * w))


class _EntityNet(nn.Module):
    """Token encoders per kind (ReLU), a readout whose queries are the robots' own encodings, then an MLP on
    [robot, pooled]."""

    def __init__(self, kinds: dict[str, int], width: int, heads: int, hidden: Sequence[int], out_dim: int) -> None:
        super().__init__()
        self.encoders = nn.ModuleDict({kind: nn.Linear(size, width) for kind, size in kinds.items()})
        self.readout = Readout(width, heads)
        self.head = _mlp([2 * width, *hidden, out_dim])

    def encode(self, kind: str, values: torch.Tensor) -> torch.Tensor:
        """(..., d) tokens of one kind -> (..., w); one 2-D product (a strided view would go through bmm)."""
        return F.relu(self.encoders[kind](values.reshape(-1, values.shape[-1]))).view(*values.shape[:-1], -1)

    def read(self, me: torch.Tensor, tokens: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """Encoded robots (..., Q, w) reading encoded tokens (..., T, w) -> outputs (..., Q, out_dim)."""
        return self.head(torch.cat([me, self.readout(me, tokens, mask)], dim=-1))


def _visible(block: torch.Tensor) -> torch.Tensor:
    return block[..., 0] > 0.5  # a slot's visible flag (weldcell.observations)


def _all(values: torch.Tensor) -> torch.Tensor:
    return torch.ones(values.shape[:-1], dtype=torch.bool, device=values.device)


class EntityActors(nn.Module):
    """μ: own observations (N, B, obs_dim) -> forces (N, B, act_dim) in [-1, 1], one network for every robot.

    Each robot reads its own row: itself, every arc, and the neighbour and obstacle slots it can see."""

    def __init__(self, layout: Layout, act_dim: int, hidden: Sequence[int] = (256, 128), width: int = 64, heads: int = 4) -> None:
        super().__init__()
        self.layout = layout
        kinds = {"me": SELF_SIZE, "arc": ARC_SIZE, "neighbour": NEIGHBOUR_SIZE, "obstacle": OBSTACLE_SIZE}
        self.net = _EntityNet(kinds, width, heads, hidden, act_dim)

    def networks(self) -> list[nn.Module]:
        """The independent networks (each clipped on its own): the one actor."""
        return [self.net]

    def pre_activation(self, obs: torch.Tensor, layout: Layout | None = None) -> torch.Tensor:
        """The outputs before tanh; ``layout``: the rows' own (another cell's size), else the one built with."""
        layout = self.layout if layout is None else layout
        me, arcs, neighbours, obstacles = layout.split(obs)  # (N, B, ...)
        net = self.net
        arcs_there, _ = layout.presence(obs)
        tokens = [net.encode("arc", arcs), net.encode("neighbour", neighbours)]  # a robot a cell lacks: an invisible slot
        masks = [_all(arcs) if arcs_there is None else arcs_there, _visible(neighbours)]
        if layout.n_obstacles:
            tokens.append(net.encode("obstacle", obstacles))
            masks.append(_visible(obstacles))
        out = net.read(net.encode("me", me).unsqueeze(-2), torch.cat(tokens, dim=-2), torch.cat(masks, dim=-1))
        return out.squeeze(-2)

    def forward(self, obs: torch.Tensor, layout: Layout | None = None) -> torch.Tensor:
        return torch.tanh(self.pre_activation(obs, layout))


class EntityCritics(nn.Module):
    """Q_1..Q_N over every robot's observation and action, one network per twin head for every robot.

    ``joint_obs`` (M, B, N*obs_dim) and ``joint_act`` (M', B, N*act_dim), the robots in index order
    (``MADDPG.joint`` leaves them so for this critic), M and M' 1 or N -> (heads, N, B), as
    ``agents.networks.Critics``. The cell is encoded once per sample, in the cell's frame: a token per
    robot (its own 6 numbers, its action, the end of the seam it welds), per arc (its ends, welded, being
    welded) and per obstacle that some robot senses. Q_i is robot i's token reading all of them, so the
    critics of all robots share the encoding, and only robot i's token tells Q_i which robot it is.
    Where the actions differ per row (the actor loss: row i holds μ_i(o_i)), row i's robot tokens are
    encoded with them and only robot i reads them.
    """

    def __init__(self, layout: Layout, act_dim: int, hidden: Sequence[int] = (256, 128, 64), n_heads: int = 1,
                 width: int = 64, heads: int = 4) -> None:
        super().__init__()
        self.layout, self.act_dim, self.n_heads = layout, act_dim, n_heads
        kinds = {"robot": SELF_SIZE + act_dim + 2, "arc": 2 + 2 + 2, "obstacle": OBSTACLE_SIZE}
        self.nets = nn.ModuleList(_EntityNet(kinds, width, heads, hidden, 1) for _ in range(n_heads))

    def networks(self) -> list[nn.Module]:
        """The independent networks (each clipped on its own): one per twin head."""
        return list(self.nets)

    def cell_tokens(self, joint_obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, tuple[torch.Tensor, torch.Tensor]]:
        """The cell in its own frame from (M, B, N*obs_dim): robots (M, B, N, 8) before their actions, arcs
        (M, B, m, 6), and obstacles (M, B, k, 4) with their mask (M, B, k)."""
        obs = joint_obs.unflatten(-1, (self.layout.n_robots, -1))
        selves, arcs, _, obstacles = self.layout.split(obs)  # (M, B, n, ...)
        where = selves[..., :2]  # every robot's position: each robot's relative numbers become the cell's frame
        arcs_0 = arcs[..., 0, :, :]  # every robot sees every arc; robot 0's copy, back in the cell's frame
        p0 = where[..., 0, None, :]
        # Robot k's seam end while it welds (its welded-by-me-now arc), else 0: which robot welds what.
        seam_end = (arcs[..., 2:4] * arcs[..., ARC_WELDED_BY_ME, None]).sum(dim=-2) + where * selves[..., 4, None]
        robots = torch.cat([selves, seam_end], dim=-1)  # (M, B, n, 8)
        being_welded = arcs[..., ARC_WELDED_BY_ME].amax(dim=-2)  # (M, B, m): some robot welds it now
        fixed = torch.cat([arcs_0[..., 0:2] + p0, arcs_0[..., 2:4] + p0, arcs_0[..., ARC_WELDED, None], being_welded[..., None]], dim=-1)
        seen = _visible(obstacles).to(obs.dtype)  # (M, B, n, k)
        count = seen.sum(dim=-2)
        centre = ((obstacles[..., 1:3] + where[..., None, :]) * seen[..., None]).sum(dim=-3) / count.clamp(min=1.0)[..., None]
        radius = (obstacles[..., 3] * seen).amax(dim=-2)
        visible = count > 0
        obstacle_tokens = torch.cat([visible.to(obs.dtype)[..., None], centre, radius[..., None]], dim=-1)
        return robots, fixed, (obstacle_tokens, visible)

    def forward(self, joint_obs: torch.Tensor, joint_act: torch.Tensor, heads: int | None = None) -> torch.Tensor:
        n = self.layout.n_robots
        rows = max(joint_obs.shape[0], joint_act.shape[0])
        if {joint_obs.shape[0], joint_act.shape[0]} - {1, rows} or rows not in (1, n):
            raise ValueError(f"entity critics take 1 or {n} input rows, got {joint_obs.shape[0]} and {joint_act.shape[0]}")
        robots, arcs, (obstacles, seen) = self.cell_tokens(joint_obs)
        actions = joint_act.unflatten(-1, (n, self.act_dim))
        robots = torch.cat([robots.expand(rows, *robots.shape[1:]), actions.expand(rows, *actions.shape[1:])], dim=-1)
        arcs_there, robots_there = self.layout.presence(joint_obs.unflatten(-1, (n, -1))[..., 0, :])  # robot 0's row: every row has them
        masks = [_all(robots) if robots_there is None else robots_there.expand(rows, -1, -1),
                 (_all(arcs) if arcs_there is None else arcs_there).expand(rows, -1, -1)]
        masks += [seen.expand(rows, -1, -1)] if self.layout.n_obstacles else []
        mask = torch.cat(masks, dim=-1)  # the same for every head
        out = []
        for net in self.nets[: self.n_heads if heads is None else heads]:
            e_robots = net.encode("robot", robots)  # (rows, B, n, w)
            tokens = [e_robots, net.encode("arc", arcs).expand(rows, -1, -1, -1)]
            if self.layout.n_obstacles:
                tokens.append(net.encode("obstacle", obstacles).expand(rows, -1, -1, -1))
            tokens_ = torch.cat(tokens, dim=-2)
            if rows == 1:  # every robot reads the one encoding: (1, B, n, 1) -> (n, B)
                out.append(net.read(e_robots, tokens_, mask)[0, :, :, 0].T)
            else:  # row i is robot i's: only robot i reads it -> (n, B)
                me = e_robots[torch.arange(n), :, torch.arange(n)].unsqueeze(-2)  # (n, B, 1, w)
                out.append(net.read(me, tokens_, mask)[..., 0, 0])
        return torch.stack(out)
