# mkdata developer entry points. Each target creates .venv when it is missing.
PYTHON ?= python3.11
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
DEMO_OUT ?= demo-output
# make bench DEVICE=cuda runs the benchmarks on the GPU
DEVICE ?= $(shell $(BIN)/python -c "import torch; print('cuda' if torch.cuda.is_available() else 'cpu')" 2>/dev/null || echo cpu)

.PHONY: demo test docs bench bench-compare eval layout clean-venv

$(STAMP): pyproject.toml
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e ".[dev,ray,cloud]"
	@touch $(STAMP)

demo: $(STAMP)
	$(BIN)/python -m mkdata.demo --out $(DEMO_OUT)

test: $(STAMP)
	$(BIN)/python -m pytest -q -ra

# The documentation site (docs/ and the API reference from the docstrings); warnings are errors.
docs: $(STAMP)
	$(BIN)/mkdocs build --strict

bench: $(STAMP)
	$(BIN)/python benchmarks/run.py --out bench-results --device $(DEVICE)
	$(BIN)/python benchmarks/bench_concurrency.py --out bench-results/concurrency.json
	$(BIN)/python benchmarks/bench_large_photo.py --out bench-results/large_photo.json
	$(BIN)/python benchmarks/bench_kernels.py --repeats 15 --out bench-results/kernels.json
	$(BIN)/python benchmarks/bench_cluster.py --out bench-results/cluster.json

# The speed against another checkout, side by side: make bench-compare BASELINE=/tmp/base
# (git worktree add /tmp/base 2c7c278 gives the tree the targets of issue J are set against).
BASELINE ?=
bench-compare: $(STAMP)
	@test -n "$(BASELINE)" || (echo "give BASELINE=/path/to/another/mkdata/tree" && exit 2)
	$(BIN)/python benchmarks/bench_speed.py --baseline $(BASELINE) --out bench-results/speed.json
	$(BIN)/python benchmarks/bench_concurrency.py --baseline $(BASELINE) --repeats 3 --out bench-results/concurrency.json
	$(BIN)/python benchmarks/bench_large_photo.py --baseline $(BASELINE) --out bench-results/large_photo.json

# Quality figures of the README and docs/: mkdata eval (synthetic ground truth needs no data; the
# real-data evaluations build ../shared/data samples into bench-results/ first; eval removal
# paints makeup on the bare faces of held-out collections, docs/extraction.md).
SHARED ?= ../shared/data
eval: $(STAMP)
	$(BIN)/mkdata eval synthetic --n 12 --bases $(SHARED)/mt-sample/images/non-makeup -o bench-results/eval_synthetic.json
	$(BIN)/mkdata eval relight --faces 3 --lightings 3 --bases $(SHARED)/mt-sample/images/non-makeup -o bench-results/eval_relight.json
	$(BIN)/mkdata eval real $(SHARED)/mt-sample -o bench-results/eval_real_mt.json
	$(BIN)/mkdata eval real $(SHARED)/ladn-sample -o bench-results/eval_real_ladn.json
	$(BIN)/mkdata eval false-makeup bench-results/eval_real_mt-dataset -o bench-results/eval_false_makeup_mt.json
	$(BIN)/mkdata eval false-makeup bench-results/eval_real_ladn-dataset -o bench-results/eval_false_makeup_ladn.json
	$(BIN)/mkdata eval removal $(SHARED)/ladn-sample --pipeline preview -o bench-results/removal_preview_ladn-sample.json
	# the label-free mask against the label maps, and its texture test downstream (docs/pipeline.md)
	$(BIN)/python benchmarks/bench_masks.py --thresholds 0.75 1 1.25 1.5 2 --out bench-results/masks.json --sheet bench-results/masks_wild.png
	# (the threshold fitted on mt-sample, 1, on ladn and wild; the one fitted on ladn-sample, 0.75,
	# on mt; and 2, chosen by eye on the wild-sample sheet, on all three), against preview with one
	# look per face
	$(BIN)/mkdata eval removal $(SHARED)/mt-sample --pipeline preview -o bench-results/removal_preview-looks1_mt-sample.json
	for r in ladn:1 wild:1 mt:0.75 ladn:2 wild:2 mt:2; do c=$${r%:*}; t=$${r#*:}; \
	  $(BIN)/mkdata eval removal $(SHARED)/$$c-sample --pipeline benchmarks/data/preview-texture$$t.toml -o bench-results/removal_preview-texture$${t}_$$c-sample.json || exit 1; \
	done
	$(BIN)/mkdata eval removal $(SHARED)/wild-sample --pipeline preview -o bench-results/removal_preview_wild-sample.json
	$(BIN)/mkdata eval removal $(SHARED)/wild-sample -o bench-results/removal_eg2023_wild-sample.json
	$(BIN)/mkdata eval removal $(SHARED)/mt-sample --pipeline preview --looks 3 -o bench-results/removal_preview_mt-sample.json
	# the learned coverage: trained on one collection's bare faces (the bare runs above are reused),
	# measured on the others, with its defaults (lips agree, eyes union, bare skin the mean of its
	# removal head and the prior), with the network's lips alone, with the bare skin of the prior or
	# of the head alone, and with the network's eyeshadow alone (--eyes network); every variant
	# scores the default's decompositions (--work), the default last
	$(BIN)/mkdata train coverage $(SHARED)/mt-sample --looks 4 --work bench-results/removal_preview_mt-sample-cases -o bench-results/coverage-mt.pt
	$(BIN)/mkdata train coverage $(SHARED)/ladn-sample --looks 4 --work bench-results/removal_preview_ladn-sample-cases -o bench-results/coverage-ladn.pt
	for c in mt ladn; do \
	  $(BIN)/python benchmarks/coverage_variant.py bench-results/coverage-$$c.pt --lips network -o bench-results/coverage-network-lips-$$c.pt && \
	  $(BIN)/python benchmarks/coverage_variant.py bench-results/coverage-$$c.pt --bare prior -o bench-results/coverage-prior-bare-$$c.pt && \
	  $(BIN)/python benchmarks/coverage_variant.py bench-results/coverage-$$c.pt --bare network -o bench-results/coverage-network-bare-$$c.pt && \
	  $(BIN)/python benchmarks/coverage_variant.py bench-results/coverage-$$c.pt --eyes network -o bench-results/coverage-eyes-network-$$c.pt || exit 1; \
	done
	for m in coverage coverage-network-lips coverage-prior-bare coverage-network-bare coverage-eyes-network coverage; do \
	  $(BIN)/mkdata eval removal $(SHARED)/ladn-sample --pipeline preview --extractor bench-results/$$m-mt.pt --work bench-results/removal_coverage_ladn-sample-cases -o bench-results/removal_$${m}_ladn-sample.json && \
	  $(BIN)/mkdata eval removal $(SHARED)/wild-sample --pipeline preview --extractor bench-results/$$m-mt.pt --work bench-results/removal_coverage_wild-sample-cases -o bench-results/removal_$${m}_wild-sample.json && \
	  $(BIN)/mkdata eval removal $(SHARED)/mt-sample --pipeline preview --extractor bench-results/$$m-ladn.pt --work bench-results/removal_coverage_mt-sample-cases -o bench-results/removal_$${m}_mt-sample.json || exit 1; \
	done
	# more steps, and 63 more bare faces (faces-256 portraits labelled bare by eye), each scored on
	# the held-out decompositions above (docs/extraction.md, "More steps, and more varied bare faces")
	$(BIN)/python benchmarks/bare_folder.py benchmarks/data/faces-256-bare.txt $(SHARED)/faces-256 -o bench-results/faces-256-bare
	$(BIN)/mkdata train coverage $(SHARED)/mt-sample --looks 4 --steps 6000 --threads 2 --work bench-results/removal_preview_mt-sample-cases -o bench-results/coverage-6000steps-mt.pt
	$(BIN)/mkdata train coverage $(SHARED)/mt-sample bench-results/faces-256-bare --looks 4 --threads 2 --work bench-results/coverage-faces256-cases -o bench-results/coverage-faces256-bare-mt.pt
	$(BIN)/mkdata train coverage $(SHARED)/mt-sample bench-results/faces-256-bare --looks 4 --steps 6000 --threads 2 --work bench-results/coverage-faces256-cases -o bench-results/coverage-faces256-bare-6000steps-mt.pt
	$(BIN)/mkdata train coverage $(SHARED)/mt-sample bench-results/faces-256-bare --looks 4 --steps 6000 --threads 2 --training-seed 1 --work bench-results/coverage-faces256-cases -o bench-results/coverage-faces256-bare-6000steps-seed1-mt.pt
	for m in coverage-6000steps coverage-faces256-bare coverage-faces256-bare-6000steps coverage-faces256-bare-6000steps-seed1; do \
	  for c in ladn wild; do \
	    $(BIN)/mkdata eval removal $(SHARED)/$$c-sample --pipeline preview --extractor bench-results/$$m-mt.pt --work bench-results/removal_coverage_$$c-sample-cases -o bench-results/removal_$${m}_$$c-sample.json || exit 1; \
	  done; \
	done
	# mirrored training examples (--flip 0.5) against none, two seeds at one thread each
	# (docs/extraction.md, "Mirrored training examples")
	for f in 0 0.5; do for s in 0 1; do \
	  $(BIN)/mkdata train coverage $(SHARED)/mt-sample --looks 4 --threads 1 --flip $$f --training-seed $$s --work bench-results/removal_preview_mt-sample-cases -o bench-results/coverage-threads1-flip$$f-seed$$s-mt.pt || exit 1; \
	  for c in ladn wild; do \
	    $(BIN)/mkdata eval removal $(SHARED)/$$c-sample --pipeline preview --extractor bench-results/coverage-threads1-flip$$f-seed$$s-mt.pt --work bench-results/removal_coverage_$$c-sample-cases -o bench-results/removal_coverage-threads1-flip$$f-seed$${s}_$$c-sample.json || exit 1; \
	  done; \
	done; done
	# one light colour (docs/extraction.md, "One light colour"): the prior and two trainings on
	# decompositions made with the preview-one-light preset, and Table 1 of both presets
	for c in ladn wild; do \
	  $(BIN)/mkdata eval removal $(SHARED)/$$c-sample --pipeline preview-one-light --work bench-results/removal_one-light_$$c-sample-cases -o bench-results/removal_preview-one-light_$$c-sample.json || exit 1; \
	done
	for s in 0 1; do \
	  $(BIN)/mkdata train coverage $(SHARED)/mt-sample --pipeline preview-one-light --looks 4 --threads 1 --training-seed $$s --work bench-results/coverage-one-light-cases -o bench-results/coverage-one-light-threads1-seed$$s-mt.pt || exit 1; \
	  for c in ladn wild; do \
	    $(BIN)/mkdata eval removal $(SHARED)/$$c-sample --pipeline preview-one-light --extractor bench-results/coverage-one-light-threads1-seed$$s-mt.pt --work bench-results/removal_one-light_$$c-sample-cases -o bench-results/removal_coverage-one-light-threads1-seed$${s}_$$c-sample.json || exit 1; \
	  done; \
	done
	$(BIN)/mkdata train coverage $(SHARED)/ladn-sample --looks 4 --threads 1 --work bench-results/coverage-ladn-threads1-cases -o bench-results/coverage-threads1-seed0-ladn.pt
	$(BIN)/mkdata train coverage $(SHARED)/ladn-sample --pipeline preview-one-light --looks 4 --threads 1 --work bench-results/coverage-ladn-one-light-cases -o bench-results/coverage-one-light-threads1-seed0-ladn.pt
	$(BIN)/mkdata eval removal $(SHARED)/mt-sample --pipeline preview --extractor bench-results/coverage-threads1-seed0-ladn.pt --work bench-results/removal_coverage_mt-sample-cases -o bench-results/removal_coverage-threads1-seed0-ladn_mt-sample.json
	$(BIN)/mkdata eval removal $(SHARED)/mt-sample --pipeline preview-one-light --extractor bench-results/coverage-one-light-threads1-seed0-ladn.pt --work bench-results/removal_one-light_mt-sample-cases -o bench-results/removal_coverage-one-light-threads1-seed0-ladn_mt-sample.json
	$(BIN)/mkdata build $(SHARED)/mt-sample -o bench-results/mt-preview-dataset --pipeline preview --workers 2
	$(BIN)/mkdata build $(SHARED)/mt-sample -o bench-results/mt-one-light-dataset --pipeline preview-one-light --workers 2
	$(BIN)/python benchmarks/real_makeup_coverage.py bench-results/mt-preview-dataset --extractor bench-results/coverage-threads1-seed0-ladn.pt --out bench-results/real_makeup_coverage-threads1-seed0-ladn_mt.json
	$(BIN)/python benchmarks/real_makeup_coverage.py bench-results/mt-one-light-dataset --extractor bench-results/coverage-one-light-threads1-seed0-ladn.pt --out bench-results/real_makeup_coverage-one-light-threads1-seed0-ladn_mt.json
	$(BIN)/python benchmarks/removal_bounds.py bench-results/removal_coverage-one-light-threads1-seed0_ladn-sample.json --out bench-results/removal_bounds-one-light_ladn.json
	$(BIN)/python benchmarks/removal_bounds.py bench-results/removal_coverage-threads1-flip0-seed0_ladn-sample.json --out bench-results/removal_bounds-threads1-flip0_ladn.json
	$(BIN)/mkdata build $(SHARED)/ladn-sample -o bench-results/ladn-preview-dataset --pipeline preview --workers 2
	$(BIN)/mkdata build $(SHARED)/ladn-sample -o bench-results/ladn-one-light-dataset --pipeline preview-one-light --workers 2
	$(BIN)/python benchmarks/real_makeup_coverage.py bench-results/ladn-one-light-dataset --out bench-results/real_makeup_preview-one-light-prior_ladn.json
	for m in threads1-flip0 one-light-threads1; do for s in 0 1; do \
	  d=bench-results/ladn-preview-dataset; [ $$m = one-light-threads1 ] && d=bench-results/ladn-one-light-dataset; \
	  $(BIN)/python benchmarks/real_makeup_coverage.py $$d --extractor bench-results/coverage-$$m-seed$$s-mt.pt --out bench-results/real_makeup_coverage-$$m-seed$${s}_ladn.json || exit 1; \
	done; done
	$(BIN)/python benchmarks/light_colour.py bench-results/removal_coverage_ladn-sample-cases bench-results/removal_coverage_wild-sample-cases bench-results/removal_coverage_mt-sample-cases bench-results/removal_one-light_ladn-sample-cases bench-results/removal_one-light_wild-sample-cases bench-results/removal_one-light_mt-sample-cases --out bench-results/light_colour.json
	for p in preview preview-one-light; do \
	  $(BIN)/python benchmarks/eval_table1.py --pipeline $$p --labelled-only --limit 12 --out bench-results/table1_$${p}_mt_labelled12.json || exit 1; \
	done
	# the other direction (ladn-sample's bare faces, with and without the 63, scored on mt-sample) and
	# all three collections' bare faces (scored on wild-sample, held out from all of them)
	$(BIN)/mkdata train coverage $(SHARED)/ladn-sample --looks 4 --steps 6000 --threads 2 --work bench-results/removal_preview_ladn-sample-cases -o bench-results/coverage-6000steps-ladn.pt
	$(BIN)/mkdata train coverage $(SHARED)/ladn-sample bench-results/faces-256-bare --looks 4 --steps 6000 --threads 2 --work bench-results/coverage-ladn-faces256-cases -o bench-results/coverage-faces256-bare-6000steps-ladn.pt
	$(BIN)/mkdata train coverage $(SHARED)/ladn-sample --looks 4 --steps 6000 --threads 2 --training-seed 1 --work bench-results/removal_preview_ladn-sample-cases -o bench-results/coverage-6000steps-seed1-ladn.pt
	$(BIN)/mkdata train coverage $(SHARED)/ladn-sample bench-results/faces-256-bare --looks 4 --steps 6000 --threads 2 --training-seed 1 --work bench-results/coverage-ladn-faces256-cases -o bench-results/coverage-faces256-bare-6000steps-seed1-ladn.pt
	for m in coverage-6000steps coverage-faces256-bare-6000steps coverage-6000steps-seed1 coverage-faces256-bare-6000steps-seed1; do \
	  $(BIN)/mkdata eval removal $(SHARED)/mt-sample --pipeline preview --extractor bench-results/$$m-ladn.pt --work bench-results/removal_coverage_mt-sample-cases -o bench-results/removal_$${m}_mt-sample.json && \
	  $(BIN)/mkdata eval removal $(SHARED)/wild-sample --pipeline preview --extractor bench-results/$$m-ladn.pt --work bench-results/removal_coverage_wild-sample-cases -o bench-results/removal_$${m}-ladn_wild-sample.json || exit 1; \
	done
	$(BIN)/mkdata train coverage $(SHARED)/mt-sample $(SHARED)/ladn-sample bench-results/faces-256-bare --looks 4 --steps 6000 --threads 2 --work bench-results/coverage-three-cases -o bench-results/coverage-three-6000steps.pt
	$(BIN)/mkdata eval removal $(SHARED)/wild-sample --pipeline preview --extractor bench-results/coverage-three-6000steps.pt --work bench-results/removal_coverage_wild-sample-cases -o bench-results/removal_coverage-three-6000steps_wild-sample.json
	$(BIN)/mkdata train coverage $(SHARED)/mt-sample $(SHARED)/ladn-sample bench-results/faces-256-bare --looks 4 --steps 6000 --threads 2 --training-seed 1 --work bench-results/coverage-three-cases -o bench-results/coverage-three-6000steps-seed1.pt
	$(BIN)/mkdata eval removal $(SHARED)/wild-sample --pipeline preview --extractor bench-results/coverage-three-6000steps-seed1.pt --work bench-results/removal_coverage_wild-sample-cases -o bench-results/removal_coverage-three-6000steps-seed1_wild-sample.json
	# eg2023 runs (the default preset): the prior, the preview-trained coverage and a coverage trained
	# on eg2023 runs of mt-sample, on the same decompositions (each eg2023 evaluation's are reused)
	$(BIN)/mkdata eval removal $(SHARED)/ladn-sample -o bench-results/removal_eg2023_ladn-sample.json
	$(BIN)/mkdata train coverage $(SHARED)/mt-sample --pipeline eg2023 --looks 4 -o bench-results/coverage-mt-eg2023.pt
	$(BIN)/python benchmarks/coverage_variant.py bench-results/coverage-mt-eg2023.pt --eyes network -o bench-results/coverage-eyes-network-mt-eg2023.pt
	for c in ladn wild; do \
	  $(BIN)/mkdata eval removal $(SHARED)/$$c-sample --extractor bench-results/coverage-eyes-network-mt.pt --work bench-results/removal_eg2023_$$c-sample-cases -o bench-results/removal_coverage-on-eg2023-eyes-network_$$c-sample.json && \
	  $(BIN)/mkdata eval removal $(SHARED)/$$c-sample --extractor bench-results/coverage-eyes-network-mt-eg2023.pt --work bench-results/removal_eg2023_$$c-sample-cases -o bench-results/removal_coverage-eg2023-trained-eyes-network_$$c-sample.json && \
	  $(BIN)/mkdata eval removal $(SHARED)/$$c-sample --extractor bench-results/coverage-mt.pt --work bench-results/removal_eg2023_$$c-sample-cases -o bench-results/removal_coverage-on-eg2023_$$c-sample.json && \
	  $(BIN)/mkdata eval removal $(SHARED)/$$c-sample --extractor bench-results/coverage-mt-eg2023.pt --work bench-results/removal_eg2023_$$c-sample-cases -o bench-results/removal_coverage-eg2023-trained_$$c-sample.json || exit 1; \
	done
	# the prior's reverse split: natural colours of ladn-sample's bare runs, scored on mt-sample
	$(BIN)/mkdata train prior bench-results/removal_preview_ladn-sample-cases/*-bare -o bench-results/natural-ladn.json --name "ladn-sample bare runs"
	$(BIN)/mkdata eval removal $(SHARED)/mt-sample --pipeline preview --extractor prior:bench-results/natural-ladn.json -o bench-results/removal_prior-ladn-colours_mt-sample.json
	$(BIN)/python benchmarks/removal_bounds.py bench-results/removal_coverage_ladn-sample.json bench-results/removal_coverage_wild-sample.json bench-results/removal_coverage_mt-sample.json --out bench-results/removal_bounds.json
	# real makeup: the made-up faces of preview builds (the coverage is trained on preview albedos)
	$(BIN)/mkdata build $(SHARED)/mt-sample -o bench-results/mt-preview-dataset --pipeline preview --workers 2
	$(BIN)/mkdata build $(SHARED)/ladn-sample -o bench-results/ladn-preview-dataset --pipeline preview --workers 2
	$(BIN)/python benchmarks/real_makeup_coverage.py bench-results/mt-preview-dataset bench-results/ladn-preview-dataset --out bench-results/real_makeup_coverage.json
	# the prior's lip test: its midpoint fitted on ladn-sample, held out on the others; the real
	# makeup it finds on each collection
	$(BIN)/python benchmarks/lip_test.py --cases ladn=bench-results/removal_preview_ladn-sample-cases wild=bench-results/removal_preview_wild-sample-cases mt=bench-results/removal_preview-looks1_mt-sample-cases --real ladn=bench-results/ladn-preview-dataset mt=bench-results/mt-preview-dataset --fit ladn --out bench-results/lip_test.json
	$(BIN)/python benchmarks/lip_test.py --cases ladn=bench-results/removal_preview_ladn-sample-cases wild=bench-results/removal_preview_wild-sample-cases mt=bench-results/removal_preview-looks1_mt-sample-cases --real ladn=bench-results/ladn-preview-dataset mt=bench-results/mt-preview-dataset --natural mt=bench-results/natural-ladn.json --fit mt --out bench-results/lip_test_reverse.json
	for c in mt ladn; do $(BIN)/python benchmarks/real_makeup_coverage.py bench-results/$$c-preview-dataset --out bench-results/real_makeup_prior-lip-halves_$$c.json || exit 1; done
	for m in coverage coverage-network-lips coverage-eyes-network coverage-6000steps coverage-faces256-bare-6000steps; do \
	  $(BIN)/python benchmarks/real_makeup_coverage.py bench-results/mt-preview-dataset --extractor bench-results/$$m-ladn.pt --out bench-results/real_makeup_$${m}_mt.json && \
	  $(BIN)/python benchmarks/real_makeup_coverage.py bench-results/ladn-preview-dataset --extractor bench-results/$$m-mt.pt --out bench-results/real_makeup_$${m}_ladn.json || exit 1; \
	done
	for m in coverage-6000steps-seed1 coverage-faces256-bare-6000steps-seed1; do \
	  $(BIN)/python benchmarks/real_makeup_coverage.py bench-results/mt-preview-dataset --extractor bench-results/$$m-ladn.pt --out bench-results/real_makeup_$${m}_mt.json || exit 1; \
	done
	$(BIN)/python benchmarks/real_makeup_coverage.py bench-results/ladn-preview-dataset --extractor bench-results/coverage-faces256-bare-6000steps-seed1-mt.pt --out bench-results/real_makeup_coverage-faces256-bare-6000steps-seed1_ladn.json
	$(BIN)/python benchmarks/refine_schedules.py --folder ladn-sample --limit 10 --out bench-results/refine_schedules_ladn.json
	$(BIN)/python benchmarks/refine_schedules.py --folder wild-sample --unlabelled --limit 12 --literal '' --schedule eg2023=64x100,128x150,256x200,512x150 --schedule short512=64x100,128x150,256x200,512x50 --out bench-results/refine_schedules_lip-halves_wild.json

# Regenerate the committed UV layout data file (needs only the installed wheel and dependencies).
layout: $(STAMP)
	$(BIN)/python scripts/make_uv_layout.py --out mkdata/uv/data/mp468-v1.npz

clean-venv:
	rm -rf $(VENV)
