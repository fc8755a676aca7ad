# Set-up and entry points. `make demo` and `make test` each build .venv when it is missing.
PYTHON ?= python3.11
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.lprbench-installed

.PHONY: install demo test test-slow bench bench-gpu clean-venv

$(STAMP): pyproject.toml requirements.txt
	@$(MAKE) --no-print-directory system-deps
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	# torch and torchvision first and pinned, so that no other package can make pip resolve another torch.
	$(PY) -m pip install -q torch==2.14.1 torchvision==0.29.1
	$(PY) -m pip install -q -r requirements.txt
	$(PY) -m pip install -q --no-deps -e .
	@touch $(STAMP)

# open3d needs libusb-1.0 at import time. chromium is optional: the report's browser test skips without it, so
# failing to install it (no apt, no network, not root) is a note, never an error.
.PHONY: system-deps
system-deps:
	@if ! ldconfig -p | grep -q libusb-1.0.so.0; then \
	  if [ "$$(id -u)" = 0 ]; then apt-get update -qq && apt-get install -y -qq libusb-1.0-0; \
	  else echo "open3d needs libusb-1.0: run  sudo apt-get install -y libusb-1.0-0"; exit 1; fi; \
	fi
	@if ! command -v chromium >/dev/null 2>&1; then \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
	    (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium) \
	      || echo "could not install chromium: the report's browser test will skip"; \
	  else echo "no chromium: the report's browser test will skip (Debian: sudo apt-get install -y chromium)"; fi; \
	fi

install: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/lprbench demo

test: $(STAMP)
	$(PY) -m pytest -q

test-slow: $(STAMP)
	$(PY) -m pytest -q -m slow

bench: $(STAMP)
	$(PY) -m pytest -q -s -m benchmark tests/benchmarks

# End-to-end ImLPR ViT-S extraction on a CUDA machine: scans/s at batch 1 and 32, fp32 and bf16, stage times,
# GPU name; once with the normal-ratio channel projected by the CPU workers (normals=cpu, the default), once
# computed on the GPU (normals=device). Scans: synthetic OS2-128 unless BENCH_DATASET names real ones (e.g. a
# HeLiPR Ouster sequence).
BENCH_DATASET ?= synth:town?sessions=1&sensor=os2-128&seed=0&duration=120
bench-gpu: $(STAMP)
	for normals in cpu device; do \
	  $(VENV)/bin/lprbench bench --method imlpr --set device=cuda --set normals=$$normals --end-to-end \
	    --batch-sizes 1,32 --precisions fp32,bf16 --scans 256 --dataset '$(BENCH_DATASET)' || exit 1; \
	done

clean-venv:
	rm -rf $(VENV)
