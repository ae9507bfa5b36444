"""Run under ``mpiexec -n N``: RCB decomposition and halo selection of a random particle set
(periodic in x, open in y) against a brute-force neighbour search of the whole set.

Rank 0 prints one line ``OK <rank> <owned> <halo>`` per rank, or a rank raises."""
import sys

import numpy as np

from pipesph.engine.state import Box
from pipesph.parallel.decomposition import bisect
from pipesph.parallel.halo import select
from pipesph.parallel.launch import world
from pipesph.parallel.tools import Decomposition

comm = world()
rng = np.random.default_rng(7)
n, support = 600, 0.12
r = rng.random((n, 2)) * [1.0, 0.6]
r[:40] += [0.0, 2.0]  # a detached splash far from the rest
box = Box(lo=np.zeros(2), hi=np.array([1.0, 1.0]), periodic=np.array([True, False]))
ids = np.arange(n)

# every rank starts with the whole set (as a case creates it), keeps its region
from pipesph.engine.comm import SERIAL  # noqa: E402

regions = bisect(SERIAL, r, box, size=comm.size)
owner = regions.owner(r)
counts = np.bincount(owner, minlength=comm.size)
assert counts.sum() == n and counts.max() - counts.min() <= 1, counts
mine = owner == comm.rank
# the same regions from the distributed bisection (as a rebalance computes them)
again = bisect(comm, r[mine], box)
assert np.array_equal(again.owner(r), owner), "distributed RCB differs from the serial one"

centre = Decomposition(regions=regions, rank=comm.rank).centre
# move the owned particles a little (as within a step) before selecting the halo
own_r = r[mine] + rng.normal(scale=0.01, size=(mine.sum(), 2))
own_r[:, 0] %= 1.0
plan = select(comm, own_r, box, support, centre)
plan.exchange({"r": own_r, "id": ids[mine].astype(np.float64)})
have = set(ids[mine]) | set(plan.values["id"].astype(int))

# brute force on the whole moved set: every neighbour of an owned particle must be here
everything = np.concatenate(comm.allgather(own_r))
all_ids = np.concatenate(comm.allgather(ids[mine]))
for i in range(own_r.shape[0]):
    d = everything - own_r[i]
    d[:, 0] -= np.round(d[:, 0])  # periodic in x (length 1)
    near = all_ids[np.hypot(d[:, 0], d[:, 1]) < support]
    missing = set(near) - have
    assert not missing, f"rank {comm.rank}: neighbours {sorted(missing)[:5]} not in the halo"
lines = comm.allgather(f"OK {comm.rank} {mine.sum()} {plan.n_halo}")
if comm.is_root:  # one writer: lines of several ranks never interleave
    print("\n".join(lines))
    sys.stdout.flush()
