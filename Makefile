# radbake - one non-recursive Makefile.
#
#   make            build everything into build/
#   make test       run the whole suite: both test binaries, then one combined
#                   line "N passed, N failed" (T=NAME runs the tests whose name
#                   contains NAME)
#   make test SANITIZE=1   the same suite under ASan + UBSan (build/asan/)
#   make sample     inspect and bake the bundled sample scene into build/sample/
#   make bench      the benchmark (table on stdout, CSV in build/bench/)
#   make chart      the speed/accuracy sweep: build/chart/{sweep.csv,*.png} (~15 min;
#                   QUICK=1: ~2 min); docs/accuracy.md reads the charts
#   make fuzz       build the libFuzzer target for the OBJ loader (clang)
#   make fuzz-map   build the libFuzzer target for the .map loader (clang)
#   make fuzz-bsp   build the libFuzzer target for the .bsp reader (clang)
#   make fuzz-wire  build the libFuzzer target for the frame reader + decoder (clang)
#   make deps       install missing Debian packages (as root), the engine
#                   test's (quakespasm, xvfb, ...) too

# ---- settings ---------------------------------------------------------------
CC       ?= cc
SANITIZE ?= 0
WERROR   ?= 0
OPT      ?= -O2
# Embree 3 is optional: detected from its header unless EMBREE=0/1 is given.
EMBREE   ?= $(shell printf '\043include <embree3/rtcore.h>\n' | $(CC) -E -x c - >/dev/null 2>&1 && echo 1 || echo 0)

DEB_PKGS := build-essential pkg-config libuv1-dev libprotobuf-c-dev protobuf-c-compiler \
            libsqlite3-dev libpng-dev libsodium-dev libembree-dev clang libclang-rt-dev gnuplot-nox
# Optional: the real Quake engine the engine test (tests/test-engine.c)
# loads levels in, headless. Not needed to build; make deps installs them.
ENGINE_PKGS := quakespasm xvfb xauth libgl1-mesa-dri
# Optional: what checks scene.glb (tests/test-gltf-cli.c): node runs the
# Khronos glTF validator and serves three.js to headless Chromium. The npm
# modules (tests/web/package-lock.json) go into tests/web/node_modules,
# installed by make deps only: nothing is downloaded by a build or a test.
WEB_PKGS := nodejs chromium
# Optional: what checks deploy/k8s and deploy/slurm (tests/test-deploy.c):
# kubectl decodes the manifests offline, PyYAML reads them for
# tests/deploy-check.py, shellcheck lints the sbatch script. Debian's
# kubectl is kubernetes-client; a kubectl from another package (which
# would conflict with it) is used as it is.
DEPLOY_PKGS := python3-yaml shellcheck $(if $(shell command -v kubectl 2>/dev/null),,kubernetes-client)

ifeq ($(SANITIZE),1)
O        ?= build/asan
OPT      := -O1
SANFLAGS := -fsanitize=address,undefined -fno-sanitize-recover=all -fno-omit-frame-pointer
else
O        ?= build
SANFLAGS :=
endif

WARN     := -Wall -Wextra -Wshadow -Wstrict-prototypes -Wmissing-prototypes -Wno-unused-parameter
ifeq ($(WERROR),1)
WARN     += -Werror
endif
CPPFLAGS := -Icommon -Itools -D_POSIX_C_SOURCE=200809L -D_DEFAULT_SOURCE -MMD -MP
CFLAGS   := -std=c11 $(OPT) -g -pthread $(WARN) $(SANFLAGS)
LDFLAGS  := -pthread $(SANFLAGS)
LDLIBS   := -lpng -lm
# The job store (server/store.c) and what links it: the coordinator, the tests.
SQLITE_CFLAGS := $(shell pkg-config --cflags sqlite3 2>/dev/null)
SQLITE_LIBS   := $(or $(shell pkg-config --libs sqlite3 2>/dev/null),-lsqlite3)
ifeq ($(EMBREE),1)
CPPFLAGS += -DRB_HAVE_EMBREE=1
LDLIBS   += -lembree3
endif
# What links librbproto.a (the CLI, the coordinator, the workers, the tests).
PROTO_LIBS := -lprotobuf-c -lsodium
UV_CFLAGS  := $(shell pkg-config --cflags libuv 2>/dev/null)
UV_LIBS    := $(or $(shell pkg-config --libs libuv 2>/dev/null),-luv)
# What the service's binaries link besides librbcommon.a.
SERVICE_LIBS = $(SQLITE_LIBS) $(UV_LIBS) $(PROTO_LIBS)

# ---- sources ----------------------------------------------------------------
COMMON_SRC := $(wildcard common/*.c)
TOOLS_SRC  := $(filter-out tools/%-main.c,$(wildcard tools/*.c))
CLIENT_SRC := $(wildcard client/*.c)
# The tests: two binaries from one runner. See "---- tests" below.
TEST_SUPPORT_SRC := tests/runner.c tests/fixtures.c tests/engine.c tests/glbread.c
SERVICE_TEST_SRC := tests/test-coord.c tests/test-service.c tests/test-store.c tests/test-wire.c \
                    tests/test-wire-conn.c tests/test-worker.c tests/fuzz-wire.c \
                    tests/test-cli.c tests/test-bake-cli.c tests/test-golden.c tests/test-bench.c \
                    tests/test-bench-bake.c tests/test-lmcheck-cli.c tests/test-light-cli.c tests/test-hostile.c \
                    tests/test-gltf-cli.c tests/test-deploy.c tests/test-netns.c
COMMON_TEST_SRC  := $(filter-out $(SERVICE_TEST_SRC),$(wildcard tests/test-*.c tests/fuzz-*.c))
BENCH_SRC  := $(wildcard bench/*.c)
# The coordinator's and the worker's libraries: everything but their main.c
# (the CLI links both to run `radbake bake` on an embedded service).
SERVER_LIB_SRC := $(filter-out server/main.c,$(wildcard server/*.c))
WORKER_LIB_SRC := $(filter-out worker/main.c,$(wildcard worker/*.c))

obj = $(patsubst %.c,$(O)/obj/%.o,$(1))

COMMON_OBJ := $(call obj,$(COMMON_SRC))
TOOLS_OBJ  := $(call obj,$(TOOLS_SRC))
LIBRB      := $(O)/librbcommon.a
LIBSERVER  := $(O)/libradserver.a
LIBWORKER  := $(O)/libradworker.a

BINS := $(O)/radbake $(O)/radbake-genlevel $(O)/radbake-pathtrace $(O)/radbake-lmcheck $(O)/radbake-chart $(O)/radbake-bench \
        $(O)/tests-common $(O)/tests $(O)/librbproto.a $(LIBSERVER) $(LIBWORKER) $(O)/radbake-server $(O)/radbake-worker \
        $(O)/radbake-faultproxy

# The wire messages: generated into build/proto at build time, never committed.
# proto/*.c (the wire layer) include the generated header: it is made first
# (order-only), and -MMD records it for the rebuilds after that.
PROTO_GEN := build/proto/radbake.pb-c.c
PROTO_HDR := build/proto/radbake.pb-c.h
PROTO_OBJ := $(O)/obj/proto/radbake.pb-c.o
WIRE_SRC  := $(wildcard proto/*.c)
WIRE_OBJ  := $(call obj,$(WIRE_SRC))
LIBPROTO  := $(O)/librbproto.a

# ---- targets ----------------------------------------------------------------
.PHONY: all test sample bench chart fuzz fuzz-map fuzz-bsp fuzz-wire deps check-deps clean
all: $(BINS)

$(O)/obj/%.o: %.c
	@mkdir -p $(dir $@)
	$(CC) $(CPPFLAGS) $(CFLAGS) -c $< -o $@

# One recipe makes both files (a grouped target: never run twice under -j).
$(PROTO_GEN) $(PROTO_HDR) &: proto/radbake.proto
	@mkdir -p build/proto
	protoc-c --proto_path=proto --c_out=build/proto $<

$(PROTO_OBJ): $(PROTO_GEN) $(PROTO_HDR)
	@mkdir -p $(dir $@)
	$(CC) -Ibuild/proto $(CFLAGS) -Wno-missing-prototypes -c $< -o $@

$(WIRE_OBJ): $(O)/obj/proto/%.o: proto/%.c | $(PROTO_HDR)
	@mkdir -p $(dir $@)
	$(CC) -Ibuild/proto -Iproto $(CPPFLAGS) $(CFLAGS) -c $< -o $@

$(LIBPROTO): $(PROTO_OBJ) $(WIRE_OBJ)
	@rm -f $@
	ar rcs $@ $^

$(LIBRB): $(COMMON_OBJ) $(TOOLS_OBJ)
	@rm -f $@
	ar rcs $@ $^

# server/, worker/ and proto/ headers are seen by their own code, the CLI
# (which embeds both) and the service's tests, never by common/, tools/ or
# common/'s tests; of the product, only store.c sees SQLite's.
SERVICE_USERS := $(SERVER_LIB_SRC) server/main.c $(WORKER_LIB_SRC) worker/main.c $(CLIENT_SRC) \
                 $(SERVICE_TEST_SRC) $(BENCH_SRC)
$(call obj,$(SERVICE_USERS)): CPPFLAGS += -Iserver -Iworker -Iproto $(UV_CFLAGS)
# test-store.c also opens raw connections (old schemas, a second locker).
$(call obj,$(SERVER_LIB_SRC) tests/test-store.c): CPPFLAGS += $(SQLITE_CFLAGS)

$(LIBSERVER): $(call obj,$(SERVER_LIB_SRC))
	@rm -f $@
	ar rcs $@ $^

$(LIBWORKER): $(call obj,$(WORKER_LIB_SRC))
	@rm -f $@
	ar rcs $@ $^

$(O)/radbake: $(call obj,$(CLIENT_SRC)) $(LIBSERVER) $(LIBWORKER) $(LIBPROTO) $(LIBRB)
	$(CC) $(LDFLAGS) -o $@ $^ $(SERVICE_LIBS) $(LDLIBS)

$(O)/radbake-server: $(call obj,server/main.c) $(LIBSERVER) $(LIBPROTO) $(LIBRB)
	$(CC) $(LDFLAGS) -o $@ $^ $(SERVICE_LIBS) $(LDLIBS)

$(O)/radbake-worker: $(call obj,worker/main.c) $(LIBWORKER) $(LIBPROTO) $(LIBRB)
	$(CC) $(LDFLAGS) -o $@ $^ $(SERVICE_LIBS) $(LDLIBS)

$(O)/radbake-genlevel: $(call obj,tools/genlevel-main.c) $(LIBRB)
	$(CC) $(LDFLAGS) -o $@ $^ $(LDLIBS)

$(O)/radbake-pathtrace: $(call obj,tools/pathtrace-main.c) $(LIBRB)
	$(CC) $(LDFLAGS) -o $@ $^ $(LDLIBS)

$(O)/radbake-lmcheck: $(call obj,tools/lmcheck-main.c) $(LIBRB)
	$(CC) $(LDFLAGS) -o $@ $^ $(LDLIBS)

$(O)/radbake-chart: $(call obj,tools/chart-main.c) $(LIBRB)
	$(CC) $(LDFLAGS) -o $@ $^ $(LDLIBS)

# The bench wraps the tracer's entry points (bench/bench_luxel.c): it records
# the luxel phase's rays to replay them alone. GNU ld / lld's --wrap.
BENCH_WRAP := -Wl,--wrap=trace_occluded -Wl,--wrap=trace_occluded_many -Wl,--wrap=trace_first_hit \
              -Wl,--wrap=trace_first_hit_many
$(O)/radbake-bench: $(call obj,$(BENCH_SRC)) $(LIBSERVER) $(LIBWORKER) $(LIBPROTO) $(LIBRB)
	$(CC) $(LDFLAGS) $(BENCH_WRAP) -o $@ $^ $(SERVICE_LIBS) $(LDLIBS)

# ---- tests ------------------------------------------------------------------
# A test tool, not part of the product (deploy/ installs none of it): the
# fault-injecting TCP proxy the multi-host tests put between hosts
# (tests/faultproxy.c, tests/test-netns.c). Built by make all, so the
# tests find it beside the binaries they drive.
$(O)/radbake-faultproxy: $(call obj,tests/faultproxy.c)
	$(CC) $(LDFLAGS) -o $@ $^ -lm

# Two binaries, each tests/runner.c (fork per test under a timeout, one
# "N passed, N failed" line) with tests/fixtures.c and a set of test files:
#
#   $(O)/tests-common  COMMON_TEST_SRC: the baker's tests. Links librbcommon.a
#                      (common/ and tools/) and nothing of server/, worker/,
#                      proto/, SQLite, libuv or protobuf-c; its objects do
#                      not even get -Iserver -Iworker -Iproto.
#   $(O)/tests         SERVICE_TEST_SRC: the service's tests (coordinator,
#                      store, wire, worker, fuzz-wire's corpus replay) and
#                      the end-to-end tests of the binaries that embed the
#                      service (radbake, radbake-bench).
#
# A new tests/test-*.c or tests/fuzz-*.c goes into tests-common by default;
# add it to SERVICE_TEST_SRC (above, under sources) when it includes a
# server/, worker/ or proto/ header or drives radbake / radbake-bench.
# Test objects are linked directly (not from an archive) so that every
# TEST() constructor is kept. TEST_SUPPORT_SRC is in both: the runner,
# fixtures.c and engine.c (a real Quake engine as an oracle, tests/engine.h:
# common/image.c and libpng only).
$(O)/tests-common: $(call obj,$(TEST_SUPPORT_SRC) $(COMMON_TEST_SRC)) $(LIBRB)
	$(CC) $(LDFLAGS) -o $@ $^ $(LDLIBS)

$(O)/tests: $(call obj,$(TEST_SUPPORT_SRC) $(SERVICE_TEST_SRC)) $(LIBSERVER) $(LIBWORKER) $(LIBPROTO) $(LIBRB)
	$(CC) $(LDFLAGS) -o $@ $^ $(SERVICE_LIBS) $(LDLIBS)

# The suite. Dependencies are checked (and installed when root) first, then
# the build is re-read so that what was just installed is detected. Both
# binaries run (the second even if the first fails); each ends with
# "N passed, N failed", and the last line adds them up. make test fails
# if a test failed or a binary ended without its summary line (a crash).
TEST_BINS := $(O)/tests-common $(O)/tests
test:
	@$(MAKE) --no-print-directory check-deps
	@$(MAKE) --no-print-directory all
	@p=0; f=0; st=0; \
	for b in $(TEST_BINS); do \
	    echo "== $$b $(T)"; \
	    (RB_BINDIR=$(O) RB_SRCDIR=. $$b $(T); echo $$? > $(O)/test-rc.txt) | tee $(O)/test-out.txt; \
	    rc=$$(cat $(O)/test-rc.txt); line=$$(tail -n 1 $(O)/test-out.txt); \
	    case "$$line" in *" passed, "*" failed") ;; *) echo "$$b: no summary line (exit $$rc)"; st=2; continue;; esac; \
	    set -- $$line; p=$$((p + $$1)); f=$$((f + $$3)); \
	    if [ $$rc -ne 0 ] && [ $$st -eq 0 ]; then st=1; fi; \
	done; \
	echo "$$p passed, $$f failed"; exit $$st

SAMPLE := scenes/cornell/CornellBox-Original.obj
sample:
	@$(MAKE) --no-print-directory check-deps
	@$(MAKE) --no-print-directory all
	$(O)/radbake inspect $(SAMPLE)
	$(O)/radbake bake $(SAMPLE) -o build/sample
	@echo "sample bake written to build/sample/ (open preview.png, or scene.obj in any OBJ viewer)"

bench:
	@$(MAKE) --no-print-directory check-deps
	@$(MAKE) --no-print-directory all
	@mkdir -p build/bench
	$(O)/radbake-bench --csv build/bench/geometry.csv $(BENCH_ARGS)

# The speed/accuracy sweep (tools/chart-main.c) and its charts (tools/chart.gp).
# References are cached in build/chart/ref/ (rm it to recompute them).
# QUICK=1: fewer settings, coarser references, for CI.
CHART_DIR := build/chart
chart:
	@$(MAKE) --no-print-directory check-deps
	@$(MAKE) --no-print-directory all
	@mkdir -p $(CHART_DIR)
	$(O)/radbake-chart --out $(CHART_DIR) $(if $(filter 1,$(QUICK)),--quick) $(CHART_ARGS)
	gnuplot -e "dir='$(CHART_DIR)'" tools/chart.gp
	@echo "charts: $(CHART_DIR)/speed-accuracy.png $(CHART_DIR)/convergence.png $(CHART_DIR)/luxels.png $(CHART_DIR)/adaptive.png (docs/ holds the committed copies)"

# libFuzzer build of the OBJ loader: build/fuzz/fuzz-obj tests/corpus/obj
fuzz:
	@mkdir -p build/fuzz
	clang -std=c11 -g -O1 -fsanitize=fuzzer,address,undefined -fno-sanitize-recover=all -DRB_FUZZ_LIBFUZZER=1 \
	    -Icommon -D_POSIX_C_SOURCE=200809L -D_DEFAULT_SOURCE \
	    tests/fuzz-obj.c common/obj.c common/scene.c common/polydecomp.c common/scenedup.c common/winding.c common/rb.c \
	    common/fs.c -lm -o build/fuzz/fuzz-obj
	@mkdir -p build/fuzz/corpus
	@echo "run: build/fuzz/fuzz-obj -artifact_prefix=build/fuzz/ -max_total_time=60 build/fuzz/corpus tests/corpus/obj"
	@echo "(new inputs go to build/fuzz/corpus; crash-/slow-unit-/leak-/timeout-/oom- files to build/fuzz/)"

# libFuzzer build of the .map loader (tests/fuzz-map.c), seeded by tests/corpus/map
fuzz-map:
	@mkdir -p build/fuzz/map
	clang -std=c11 -g -O1 -fsanitize=fuzzer,address,undefined -fno-sanitize-recover=all -DRB_FUZZ_LIBFUZZER=1 \
	    -Icommon -Itools -D_POSIX_C_SOURCE=200809L -D_DEFAULT_SOURCE \
	    tests/fuzz-map.c $(COMMON_SRC) -lpng -lm -pthread \
	    $(if $(filter 1,$(EMBREE)),-DRB_HAVE_EMBREE=1 -lembree3,) -o build/fuzz/fuzz-map
	@echo "run: build/fuzz/fuzz-map -artifact_prefix=build/fuzz/ -max_total_time=60 build/fuzz/map tests/corpus/map"
	@echo "(new inputs go to build/fuzz/map; crash-/slow-unit-/leak-/timeout-/oom- files to build/fuzz/)"

# libFuzzer build of the .bsp reader (tests/fuzz-bspfile.c), seeded by tests/corpus/bsp; it
# links only what bspfile.c uses
fuzz-bsp:
	@mkdir -p build/fuzz/bsp
	clang -std=c11 -g -O1 -fsanitize=fuzzer,address,undefined -fno-sanitize-recover=all -DRB_FUZZ_LIBFUZZER=1 \
	    -Icommon -Itools -D_POSIX_C_SOURCE=200809L -D_DEFAULT_SOURCE \
	    tests/fuzz-bspfile.c common/bspfile.c common/qpalette.c common/fs.c common/rb.c -lm -o build/fuzz/fuzz-bsp
	@echo "run: build/fuzz/fuzz-bsp -artifact_prefix=build/fuzz/ -max_total_time=60 build/fuzz/bsp tests/corpus/bsp"
	@echo "(new inputs go to build/fuzz/bsp; crash-/slow-unit-/leak-/timeout-/oom- files to build/fuzz/)"

# libFuzzer build of the frame reader + decoder (tests/fuzz-wire.c), seeded by tests/corpus/wire
fuzz-wire: $(PROTO_GEN) $(PROTO_HDR)
	@mkdir -p build/fuzz
	clang -std=c11 -g -O1 -fsanitize=fuzzer,address,undefined -fno-sanitize-recover=all -DRB_FUZZ_LIBFUZZER=1 \
	    -Icommon -Itools -Iproto -Ibuild/proto -D_POSIX_C_SOURCE=200809L -D_DEFAULT_SOURCE \
	    tests/fuzz-wire.c proto/*.c $(PROTO_GEN) $(COMMON_SRC) \
	    $(PROTO_LIBS) -lpng -lm -pthread -o build/fuzz/fuzz-wire
	@echo "run: mkdir -p build/fuzz/wire && build/fuzz/fuzz-wire -artifact_prefix=build/fuzz/ -max_total_time=60 build/fuzz/wire tests/corpus/wire"
	@echo "(new inputs go to the first directory; tests/corpus/wire holds only the ok-/bad- seeds)"

# Installs missing packages when root; otherwise prints the apt-get line.
# $(1): required (the build fails without them), $(2): optional (noted only).
# make deps installs both lists; check-deps (before test, sample, bench,
# chart) only the build's, and notes the engine's: without them the engine
# test is skipped, nothing fails.
define deps_sh
missing=""; for p in $(1); do \
    dpkg-query -W -f='$${Status}' $$p 2>/dev/null | grep -q 'ok installed' || missing="$$missing $$p"; \
done; \
optional=""; for p in $(2); do \
    dpkg-query -W -f='$${Status}' $$p 2>/dev/null | grep -q 'ok installed' || optional="$$optional $$p"; \
done; \
if [ -n "$$optional" ]; then \
    echo "note: not installed:$$optional (the tests that need them are skipped; make deps installs them)"; \
fi; \
if [ -n "$$missing" ]; then \
    if [ "$$(id -u)" = 0 ]; then \
        echo "installing:$$missing"; \
        apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $$missing; \
    else \
        echo "missing packages; run as root:"; \
        echo "  apt-get update && apt-get install -y$$missing"; exit 1; \
    fi; \
fi
endef

check-deps:
	@$(call deps_sh,$(DEB_PKGS),$(ENGINE_PKGS) $(WEB_PKGS) $(DEPLOY_PKGS))
	@test -d tests/web/node_modules/gltf-validator -a -d tests/web/node_modules/three || \
	    echo "note: tests/web/node_modules missing (the glTF validator and browser tests are skipped; make deps installs them)"

# npm comes with some nodejs builds (NodeSource's) and separately with
# Debian's: installed only when missing, so as not to fight the other.
# Without npm or the network the modules are noted missing, not an error.
deps:
	@$(call deps_sh,$(DEB_PKGS) $(ENGINE_PKGS) $(WEB_PKGS) $(DEPLOY_PKGS),)
	@if ! command -v npm >/dev/null 2>&1 && [ "$$(id -u)" = 0 ]; then \
	    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq npm || true; \
	fi; \
	if command -v npm >/dev/null 2>&1; then \
	    npm ci --prefix tests/web --no-audit --no-fund --loglevel=error || \
	        echo "note: npm ci in tests/web failed (the glTF validator and browser tests will be skipped)"; \
	else \
	    echo "note: no npm (the glTF validator and browser tests will be skipped)"; \
	fi

clean:
	rm -rf build

# The headers each object was built from, in whichever tree O names (a
# side build in O=/tmp/x must rebuild after a header change too).
-include $(shell find $(O) -name '*.d' 2>/dev/null)
