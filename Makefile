# Two commands: `make run` and `make test`. Both install what they need (`make setup`).
PYTHON ?= /usr/bin/python3
NP ?= 2
export OMPI_ALLOW_RUN_AS_ROOT = 1
export OMPI_ALLOW_RUN_AS_ROOT_CONFIRM = 1
export OMPI_MCA_rmaps_base_oversubscribe = 1
export XDG_CACHE_HOME = $(CURDIR)/.cache
export OMP_NUM_THREADS = 1
export OPENBLAS_NUM_THREADS = 1

DEBIAN_PACKAGES = liggghts libliggghts-dev liggghts-doc python3-dolfinx python3-gmsh \
	python3-meshio python3-mpi4py python3-h5py python3-scipy python3-matplotlib \
	python3-pytest python3-tqdm python3-pint python3-pydantic openmpi-bin libopenblas0-pthread calculix-ccx \
	python3-pytest-xdist libmumps-5.5 libmetis5
STAMP = .cache/setup.stamp

.PHONY: setup run test test-fast settle compress bulge compare-bulge elbow elbow-fine elbow-stiff elbow-paper compare-elbow compare-elbow-short elbow-small compare-half tradeoff tradeoff-elbow settle-mpi elbow-mpi mpi-small bench-accel bench-solve extremes kn-sweep scheme-independence relax-study validate-fem limit-point-reference limit-point-options push-bend perf-fem clean
setup: $(STAMP)
$(STAMP): Makefile
	@missing=$$(for p in $(DEBIAN_PACKAGES); do dpkg-query -W -f='$${Status}\n' $$p 2>/dev/null \
	  | grep -q 'install ok installed' || echo $$p; done); \
	if [ -n "$$missing" ]; then \
	  echo "installing:$$missing"; \
	  SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
	  $$SUDO apt-get update -q && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -q \
	    --no-install-recommends $$missing; \
	fi
	@$(PYTHON) -c "import dolfinx, gmsh, meshio, mpi4py, h5py, scipy, matplotlib, pint, pydantic, pytest, xdist"
	@mkdir -p .cache && touch $@

# A case on the cores free now (the cores less the load average, at least 1): mpirun with 2 or more, else
# serial; it says which. RUN_NP=1 runs serial.
define on_free_cores
	@np=$${RUN_NP:-$$($(PYTHON) -c "import os; n = os.cpu_count(); print(max(1, min(n, round(n - os.getloadavg()[0]))))")}; \
	launch=; how="serial; MPI ranks when 2 or more are free"; \
	if [ "$$np" -gt 1 ]; then launch="mpirun -np $$np"; how="on $$np MPI ranks; serial: RUN_NP=1"; fi; \
	echo "make $@: $(1) $$how ($$(getconf _NPROCESSORS_ONLN) cores, load $$(cut -d' ' -f1 /proc/loadavg))"; \
	$$launch $(PYTHON) -m orchestrator run $(1) --out $(2)
endef

# The default elbow on the free cores. `make elbow` is always serial.
run: setup
	$(call on_free_cores,cases/elbow.toml,runs/elbow)

settle: setup
	$(PYTHON) -m orchestrator run cases/settle.toml --out runs/settle

compress: setup
	$(PYTHON) -m orchestrator run cases/compress.toml --out runs/compress

bulge: setup
	$(PYTHON) -m orchestrator run cases/bulge.toml --out runs/bulge

# Push-bending to a 90° elbow, serial (9,812 Hertz balls in the half model, 32 elements around, strongly
# coupled: hours; docs/performance.md).
elbow: setup
	$(PYTHON) -m orchestrator run cases/elbow.toml --out runs/elbow

# The default elbow on the mesh the tube needs past its limit point (graded 0.625 mm, selective), on the
# free cores: long (docs/performance.md).
elbow-fine: setup
	$(call on_free_cores,cases/elbow-fine.toml,runs/elbow-fine)

# elbow with a 10x stiffer filler (kn 2e6 N/m), which delays the collapse behind the leading plug; it stops
# at 31.4 mm on the wrinkle limit (3.3x the DEM time; on 2 cores: mpirun -np 2 ... cases/elbow-stiff.toml).
elbow-stiff: setup
	$(PYTHON) -m orchestrator run cases/elbow-stiff.toml --out runs/elbow-stiff

# The paper's parameters (R = 90 mm, 1.58 mm balls, 64 around, 5 elements per ball along): long, not in CI.
elbow-paper: setup
	$(PYTHON) -m orchestrator run cases/elbow-paper.toml --out runs/elbow-paper

# A case with the accelerator off, eq. 3.2 and eq. 3.1 (case variants and runs in runs/compare-$(1)/),
# the three side by side at once, so that each sees the same load of this shared machine
# (cpu_time_s in each summary: the cost of the run itself). The accelerator relaxes to the case's
# dem.settle_tolerance, as the run without it does. Output in runs/compare-$(1)/<mode>.out.
COMPARE_MODES = off eq3.2 eq3.1
define compare_modes
	mkdir -p runs/compare-$(1)
	tol=$$(sed -n 's/^settle_tolerance *= *\([0-9.e+-]*\).*/\1/p' cases/$(1).toml); \
	pids=; for m in $(2); do \
	  sed 's/^\[output\]/[accelerator]\nmode = "'$$m'"\ntolerance = '$${tol:-1e-4}'\n\n[output]/' cases/$(1).toml > runs/compare-$(1)/$(1)-$$m.toml || exit 1; \
	  $(PYTHON) -m orchestrator run runs/compare-$(1)/$(1)-$$m.toml --out runs/compare-$(1)/$$m \
	    > runs/compare-$(1)/$$m.out 2>&1 & pids="$$pids $$!"; \
	done; \
	echo "compare-$(1): $(2) running side by side (progress: tail -f runs/compare-$(1)/<mode>.out)"; \
	failed=0; for p in $$pids; do wait $$p || failed=1; done; \
	tail -n 3 $(addprefix runs/compare-$(1)/,$(addsuffix .out,$(2))); exit $$failed
endef

# elbow in the three modes, side by side, with the Table-1-style runs/compare-elbow/table.json.
compare-elbow: setup
	$(call compare_modes,elbow,$(COMPARE_MODES))
	$(PYTHON) -m orchestrator compare $(addprefix runs/compare-elbow/,$(COMPARE_MODES)) --out runs/compare-elbow/compare.png --table runs/compare-elbow/table.json

# The elbow's first 6 mm as shipped (Hertz filler, strong coupling), accelerator off and eq. 3.1
# side by side (about 7 minutes), with runs/compare-elbow-short/table.json.
compare-elbow-short: setup
	$(call compare_modes,elbow-short,off eq3.1)
	$(PYTHON) -m orchestrator compare $(addprefix runs/compare-elbow-short/,off eq3.1) --out runs/compare-elbow-short/compare.png --table runs/compare-elbow-short/table.json

# The short elbow (cases/elbow-small.toml, half model, about 3 minutes).
elbow-small: setup
	$(PYTHON) -m orchestrator run cases/elbow-small.toml --out runs/elbow-small

# The short elbow as the full model and as the half model, side by side (about 8 minutes).
compare-half: setup
	mkdir -p runs/compare-half
	sed 's/^symmetry = "half"/symmetry = "full"/' cases/elbow-small.toml > runs/compare-half/elbow-small-full.toml
	$(PYTHON) -m orchestrator run runs/compare-half/elbow-small-full.toml --out runs/compare-half/full
	$(PYTHON) -m orchestrator run cases/elbow-small.toml --out runs/compare-half/half
	$(PYTHON) -m orchestrator compare runs/compare-half/full runs/compare-half/half --out runs/compare-half/compare.png

compare-bulge: setup
	$(call compare_modes,bulge,$(COMPARE_MODES))
	$(PYTHON) -m orchestrator compare $(addprefix runs/compare-bulge/,$(COMPARE_MODES)) --out runs/compare-bulge/compare.png

# Speed against accuracy: settings varied one at a time around the finest, table.json and tradeoff.png.
# tradeoff: the bulge case (accelerator tolerance, increments, ball size, FEM mesh; about 20 minutes).
# tradeoff-elbow: the same on the elbow's first 10 deg (long: about 1.5 hours). Neither is a CI test.
TRADEOFF_ARGS = --set accelerator.mode eq3.2 --vary accelerator.tolerance 1e-4 1e-2 \
	--vary load.increments 8 4 2 --vary particles.diameter '2.5 mm' '3 mm' '4 mm' --vary fem.around 64 32
tradeoff: setup
	$(PYTHON) -m orchestrator tradeoff cases/bulge.toml $(TRADEOFF_ARGS) --out runs/tradeoff

TRADEOFF_ELBOW_ARGS = --set load.stroke '7.85 mm' --set accelerator.mode eq3.2 \
	--vary accelerator.tolerance 1e-4 1e-2 --vary load.increments 4 2 \
	--vary particles.diameter '2 mm' '3 mm' --vary fem.around 32 24
tradeoff-elbow: setup
	$(PYTHON) -m orchestrator tradeoff cases/elbow.toml $(TRADEOFF_ELBOW_ARGS) --out runs/tradeoff-elbow

settle-mpi: setup
	mpirun -np $(NP) $(PYTHON) -m orchestrator run cases/settle.toml --out runs/settle-mpi

# The elbow on NP ranks (LIGGGHTS domain-decomposed, dolfinx on a partitioned mesh).
elbow-mpi: setup
	mpirun -np $(NP) $(PYTHON) -m orchestrator run cases/elbow.toml --out runs/elbow-mpi

# The short elbow serial and on NP ranks, one after the other, side by side (about 4 minutes).
mpi-small: setup
	$(PYTHON) -m orchestrator run cases/elbow-small.toml --out runs/mpi-small/np1
	mpirun -np $(NP) $(PYTHON) -m orchestrator run cases/elbow-small.toml --out runs/mpi-small/np$(NP)
	$(PYTHON) -m orchestrator compare runs/mpi-small/np1 runs/mpi-small/np$(NP) --out runs/mpi-small/compare.png

# The accelerator against tuned pure LIGGGHTS at N = 2k, 10k, 40k (long: ~1 h; not a CI test).
bench-accel: setup
	$(PYTHON) -m orchestrator bench-accel $(BENCH_ARGS)

# The accelerator's network solve on 2 ranks against each rank alone, on the 10k bench packing
# (prepared first on one process, as bench-accel does; then a few minutes; not a CI test).
bench-solve: setup
	$(PYTHON) -m orchestrator bench-solve
	mpirun -np $(NP) $(PYTHON) -m orchestrator bench-solve

# The short elbow at the edges of the process window, 16 cases one after another (about 1 h; not a CI test).
extremes: setup
	$(PYTHON) -m orchestrator extremes --out runs/extremes

# The short elbow strongly coupled at kn 2e5, 2e6, 2e7 N/m and the balls' Hertz stiffness, and staggered
# at 2e7: forming force and ovality against kn in runs/kn-sweep/stiffness.png (about 2 h; not a CI test).
kn-sweep: setup
	$(PYTHON) -m orchestrator filler-study stiffness

# The strong scheme at the Hertz stiffness (6 mm): its tolerances x0.5 and x2 and the increment halved
# move the forming force by <= 2 % and the ovality by <= 0.5 points, or the target fails (exit 1; ~30 min).
scheme-independence: setup
	$(PYTHON) -m orchestrator filler-study scheme

# The filler at the Hertz stiffness relaxed five times against one still wall at each global drag: the
# unbalanced ratio reached and how much the wall loads still change (runs/relax-study; about 10 min).
relax-study: setup
	$(PYTHON) -m orchestrator relax-study

# The tube model against analytic solutions (fine meshes; the tests run coarser ones).
validate-fem: setup
	$(PYTHON) -m orchestrator validate-fem --out runs/validate-fem

# The tube past its limit point: the CalculiX (ccx, C3D20R) study of the softening branch, the element
# length along halved from 2.5 mm (the criterion: F(10 mm) of the two finest within 2 %), one element through
# the wall, written to orchestrator/studies/data/limit_point.json, then two through (the reference), written to
# limit_point_two_through.json, then two through with a seeded imperfection (limit_point_dimple.json; long:
# about 2.5 h, 4 h and 2 h on one core from scratch; ccx's scratch files in runs/limit-point-ccx; runs
# already there or in the data files are not run again). Not a CI test.
limit-point-reference: setup
	$(PYTHON) -m orchestrator.studies.limit_point_reference --work runs/limit-point-ccx
	$(PYTHON) -m orchestrator.studies.limit_point_reference --work runs/limit-point-ccx --through 2 \
	  --sizes 2.5 0.625 0.3125 0.15625 --fine-lengths 40 20 20 10 --travels 25 25 11 11 --through-check 0 0 \
	  --around-check 0 0 0 0 --increment-check 0 0 0 0 --out orchestrator/studies/data/limit_point_two_through.json
	$(PYTHON) -m orchestrator.studies.limit_point_reference --work runs/limit-point-ccx --through 2 --dimpled \
	  --sizes 0.625 0.3125 0.15625 --fine-lengths 20 20 10 --travels 11 11 11 --through-check 0 0 \
	  --around-check 0 0 0 0 --increment-check 0 0 0 0 --out orchestrator/studies/data/limit_point_dimple.json

# The project's element and mesh options on the same problem against that reference, written to
# orchestrator/studies/data/limit_point_options.json, and the dimpled options against the dimpled series
# (limit_point_options_dimple.json; long: 6-40 min an option). Not a CI test.
limit-point-options: setup
	$(PYTHON) -m orchestrator.studies.limit_point_options --work runs/limit-point-options
	$(PYTHON) -m orchestrator.studies.limit_point_options --work runs/limit-point-options --dimpled

# The tube alone pushed 2 mm into the elbow die's bend, with and without the leading plug (a few minutes).
push-bend: setup
	$(PYTHON) -m orchestrator push-bend --out runs/push-bend

# Time per Newton iteration of the tube, default elbow and paper-scale meshes, serial and on NP ranks.
perf-fem: setup
	$(PYTHON) -m orchestrator perf-fem
	mpirun -np $(NP) $(PYTHON) -m orchestrator perf-fem

# The whole suite (what .ci/run calls), and the edit loop's subset: the solver-free and the
# cheapest solver tests (markers in pytest.ini), under 2 minutes.
# Two pytest workers (pytest-xdist), one per core; a test file runs whole in one worker.
test: setup
	$(PYTHON) -m pytest -q -n $(NP) --dist loadfile --durations=15 tests

test-fast: setup
	$(PYTHON) -m pytest -q -n $(NP) --dist loadfile --durations=5 -m "not slow and not mpi" tests

clean:
	rm -rf runs .cache
