"""The bottom layer, below the model: bad input as ``SpecError`` (``errors``), the shared reader of
specs (``spec_fields``), provenance and atomic writes (``provenance``), ``--out`` checks
(``outdir``), Ctrl-C between jit calls (``interrupt``), full-float32 matmuls (``numerics``), named
registries (``registry``), and modules callable as API functions (``callable_module``).
"""
