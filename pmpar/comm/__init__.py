"""Everything that talks MPI: slab cuts, migration, halo exchange.

Nothing in here knows physics beyond "these arrays travel with a particle"
(:data:`pmpar.comm.store.TRAVEL`) and "these arrays are copied to ghosts"
(:data:`pmpar.comm.store.GHOST`).
"""
