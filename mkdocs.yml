# The documentation site: `mkdocs serve` (live preview) or `mkdocs build` (into build/site/).
# Needs the docs extra: pip install -e '.[docs]' (also part of '.[test]').
site_name: jaxfilm
site_description: Differentiable JAX simulation of ageing paint films on triangle meshes.
docs_dir: docs
site_dir: build/site   # build/ is ignored by git
strict: true
# every broken link or anchor is a warning, so `mkdocs build --strict` (tests/test_docs.py)
# fails on it
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
  palette:
    primary: blue grey

# the hooks live in docs/_hooks and are not pages
exclude_docs: |
  _hooks/
hooks:
  - docs/_hooks/jaxfilm_docs.py
watch:
  - jaxfilm
  - notebooks

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences

plugins:
  - search
  - mkdocs-jupyter:
      include: ["*.ipynb"]
      ignore: ["*.md", "*.py"]
      execute: false
      cache: false
      include_source: true
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            extensions:
              - docs/_hooks/griffe_docstrings.py:RstToMarkdown
            docstring_style: sphinx
            show_source: false
            show_root_heading: true
            members_order: source
            filters: ["!^_"]
            heading_level: 1
            merge_init_into_class: true
            show_signature_annotations: false

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - The model: model.md
  - Command line: cli.md
  - Rendering, units, DCC tools: rendering.md
  - Notebooks:
      - Overview: notebooks/README.md
      - Quickstart: notebooks/quickstart.ipynb
      - Fitting a look: notebooks/fitting.ipynb
      - A crack photo as the target: notebooks/photo_fit.ipynb
      - Analysing a trajectory: notebooks/trajectory.ipynb
  - Benchmarks: benchmarks.md
  - API reference:
      - jaxfilm: api/jaxfilm.md
      - jaxfilm.mesh: api/mesh.md
      - jaxfilm.quality: api/quality.md
      - jaxfilm.scenes: api/scenes.md
      - jaxfilm.scenes.sampling: api/scenes-sampling.md
      - jaxfilm.scenes.plates: api/scenes-plates.md
      - jaxfilm.scenes.closed: api/scenes-closed.md
      - jaxfilm.topology: api/topology.md
      - jaxfilm.params: api/params.md
      - jaxfilm.rollout: api/rollout.md
      - jaxfilm.observables: api/observables.md
      - jaxfilm.core: api/core.md
      - jaxfilm.core.types: api/core-types.md
      - jaxfilm.core.step: api/core-step.md
      - jaxfilm.core.separate: api/core-separate.md
      - jaxfilm.core.relieve: api/core-relieve.md
      - jaxfilm.core.tear: api/core-tear.md
      - jaxfilm.core.flake: api/core-flake.md
      - jaxfilm.core.split: api/core-split.md
      - jaxfilm.core.bend: api/core-bend.md
      - jaxfilm.core.stain: api/core-stain.md
      - jaxfilm.core.slots: api/core-slots.md
      - jaxfilm.core.observables: api/core-observables.md
      - jaxfilm.core.scan: api/core-scan.md
      - jaxfilm.fracture: api/fracture.md
      - jaxfilm.stress: api/stress.md
      - jaxfilm.tearing: api/tearing.md
      - jaxfilm.pbd: api/pbd.md
      - jaxfilm.pbd.model: api/pbd-model.md
      - jaxfilm.pbd.solve: api/pbd-solve.md
      - jaxfilm.pbd.jacobi: api/pbd-jacobi.md
      - jaxfilm.pbd.gauss_seidel: api/pbd-gauss-seidel.md
      - jaxfilm.pbd.native: api/pbd-native.md
      - jaxfilm.pbd.constraints: api/pbd-constraints.md
      - jaxfilm.pbd.activity: api/pbd-activity.md
      - jaxfilm.pbd.cpu: api/pbd-cpu.md
      - jaxfilm.stains: api/stains.md
      - jaxfilm.noise: api/noise.md
      - jaxfilm.io: api/io.md
      - jaxfilm.io.layout: api/io-layout.md
      - jaxfilm.io.writer: api/io-writer.md
      - jaxfilm.io.safety: api/io-safety.md
      - jaxfilm.io.hdf5: api/io-hdf5.md
      - jaxfilm.io.reader: api/io-reader.md
      - jaxfilm.io.frames: api/io-frames.md
      - jaxfilm.io.xdmf: api/io-xdmf.md
      - jaxfilm.recording: api/recording.md
      - jaxfilm.analysis: api/analysis.md
      - jaxfilm.viz: api/viz.md
      - jaxfilm.viz.look: api/viz-look.md
      - jaxfilm.viz.render: api/viz-render.md
      - jaxfilm.viz.plots: api/viz-plots.md
      - jaxfilm.viz.pbr: api/viz-pbr.md
      - jaxfilm.export: api/export.md
      - jaxfilm.export.mesh: api/export-mesh.md
      - jaxfilm.export.usd: api/export-usd.md
      - jaxfilm.units: api/units.md
      - jaxfilm.progress: api/progress.md
      - jaxfilm.relaxed: api/relaxed.md
      - jaxfilm.fit: api/fit.md
      - jaxfilm.fit.targets: api/fit-targets.md
      - jaxfilm.fit.measures: api/fit-measures.md
      - jaxfilm.fit.photo: api/fit-photo.md
      - jaxfilm.fit.problem: api/fit-problem.md
      - jaxfilm.fit.gradient: api/fit-gradient.md
      - jaxfilm.fit.search: api/fit-search.md
      - jaxfilm.fit.hard: api/fit-hard.md
      - jaxfilm.fit.identify: api/fit-identify.md
      - jaxfilm.fit.request: api/fit-request.md
      - jaxfilm.fit.phi0: api/fit-phi0.md
      - jaxfilm.fit.distributed: api/fit-distributed.md
      - jaxfilm.threads: api/threads.md
      - jaxfilm.cache: api/cache.md
      - jaxfilm.native: api/native.md
      - jaxfilm.errors: api/errors.md
