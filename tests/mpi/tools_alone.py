"""Run under ``mpiexec -n N``: each ``parallel.*`` tool alone, through pipesph.testing.

A periodic lattice (N particles, ids 0..N-1) on every rank: ``parallel.decompose`` keeps a
share, the shares partition the ids; positions moved by a third of the box go through
``parallel.migrate`` to their new owners (still a partition, each particle in its owner's
box); ``parallel.halo_select`` + ``neighbours.cell_list`` + ``parallel.halo`` give every
rank the ids of its neighbours' particles. Rank 0 prints ``OK <checks>``; a failed check
raises on its rank (non-zero exit)."""
import numpy as np

from pipesph.engine.state import Box
from pipesph.parallel.launch import world
from pipesph.testing import context, make_state, run_tool

comm = world()
n_side = 20
lattice = (np.stack(np.meshgrid(np.arange(n_side), np.arange(n_side), indexing="ij"), -1)
           .reshape(-1, 2) + 0.5) / n_side
n = len(lattice)
box = Box(np.zeros(2), np.ones(2), np.ones(2, dtype=bool))
ctx = context()
ctx.comm = comm
state = make_state(box=box, r=lattice, m=np.full(n, 1.0 / n), id=np.arange(n),
                   scalars={"support": 0.15})


def partition_ok(state):
    ids = np.concatenate(comm.allgather(state.fields["id"]))
    assert np.array_equal(np.sort(ids), np.arange(n)), "the ranks' ids are not a partition"


run_tool("parallel.decompose", state, ctx)
partition_ok(state)
counts = comm.allgather(state.n)
# a split cannot cut a lattice column (a box boundary): balanced to one column of n_side
assert max(counts) - min(counts) <= n_side, counts
dec = state.resources["decomposition"]

state.fields["r"] = (state.fields["r"] + [1.0 / 3.0, 0.0]) % 1.0  # a third of the box
run_tool("parallel.migrate", state, ctx)
partition_ok(state)
assert np.all(dec.regions.owner(state.fields["r"]) == comm.rank), "a particle outside its box"
assert comm.size == 1 or state.scalars["migrated"] > 0

run_tool("parallel.halo_select", state, ctx)
run_tool("neighbours.cell_list", state, ctx)
run_tool("parallel.halo", state, ctx, fields=["id"])
cl = state.resources["neighbours"]
halo_ids = set(cl.halo.values["id"].astype(int))
have = halo_ids | set(state.fields["id"].astype(int))
everything = np.concatenate(comm.allgather(state.fields["r"]))
all_ids = np.concatenate(comm.allgather(state.fields["id"]))
for x in state.fields["r"]:
    d = everything - x
    d -= np.round(d)
    near = set(all_ids[np.hypot(d[:, 0], d[:, 1]) < 0.15])
    assert near <= have, f"rank {comm.rank}: {sorted(near - have)[:4]} missing"
assert comm.size == 1 or halo_ids, "no halo on a split periodic box"
assert not (halo_ids & set(state.fields["id"].astype(int))), "a halo row of an owned particle"
if comm.is_root:
    print(f"OK partition, balance, migration ({state.scalars['migrated']} moved), halo")
