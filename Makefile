# pmpar: the two commands a newcomer needs are `make demo` and `make test`.
# Both bootstrap what is missing (Debian's Open MPI and parallel HDF5, a .venv
# with h5py built against MPI HDF5; the h5py wheel is cached outside the
# checkout), idempotently. `make env` does only the set-up.

VENV    ?= .venv
PY      := $(VENV)/bin/python
NP      ?= 2
TIMEOUT ?= 1500
# Open MPI as root needs these; --oversubscribe lets 3-rank tests run on 2 cores.
export OMPI_ALLOW_RUN_AS_ROOT := 1
export OMPI_ALLOW_RUN_AS_ROOT_CONFIRM := 1
export OMPI_MCA_rmaps_base_oversubscribe := 1
# keep BLAS from spawning threads next to MPI ranks
export OPENBLAS_NUM_THREADS := 1
export OMP_NUM_THREADS := 1
MPIRUN  ?= mpirun

.PHONY: env demo test test-serial test-mpi lint clean-env

env:
	@bash tools/bootstrap.sh

# The demo run, then what to look at: a GSD file for OVITO, an animation, and the
# pictures (the body at the end coloured by fracture density, the energies with
# the balance line, broken bonds, fragments), whose paths are printed last.
DEMO := $(CURDIR)/demo-output
demo: env
	@rm -rf demo-output
	$(MPIRUN) -n $(NP) $(PY) -m pmpar run jobs/punch.toml -o demo-output
	@echo
	@echo "demo results: $(DEMO)/particles.h5 (H5MD, docs/output.md; in Python: pmpar.io.open_run)"
	@printf "for OVITO:    "; $(PY) -m pmpar export $(DEMO)
	@$(PY) -m pmpar animate $(DEMO) | sed 's/^/animation:    /'
	@echo "pictures:"
	@$(PY) -m pmpar plot $(DEMO) --frames -1

test: env
	@timeout $(TIMEOUT) $(PY) -m pytest -q -ra

lint: env
	$(VENV)/bin/ruff check pmpar tests scaling
	$(VENV)/bin/ruff format --check pmpar tests scaling

clean-env:
	rm -rf $(VENV)
