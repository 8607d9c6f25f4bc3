"""The ring's kernels and the open road's chain compiled ahead of time (``python -m
hsc_cosim.aot``, run by ``make install``): a fresh process then imports no numba."""

from __future__ import annotations

import json
import platform
import sys
from pathlib import Path

from hsc_cosim import source_digest
from hsc_cosim.models.kernels import (
    AOT_DIR,
    AOT_MODULE,
    _register_type,
    _without_blas_probe,
    type_key,
)


def build(out_dir: Path = AOT_DIR) -> Path:
    """Compile the ring's kernels and the open road's chain kernel ahead of time for the
    default ring and highway scenarios' types.

    Writes ``ring_kernels*.so`` and ``ring_kernels.json`` (the sources' digest and each
    function's argument types) in ``out_dir``; returns the module's path.
    """
    from numba.pycc import CC

    from hsc_cosim.models.chain import sample_chain_args
    from hsc_cosim.scenario.open_road import HighwayScenario
    from hsc_cosim.session.ring import sample_ring_args

    _register_type()
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / f"{AOT_MODULE}.json").unlink(missing_ok=True)  # no key for a half-built module
    cc = CC(AOT_MODULE)
    cc.output_dir = str(out_dir)
    cc.verbose = False
    types_of = {}
    for kernel, args in [*sample_ring_args(), *sample_chain_args(HighwayScenario())]:
        _without_blas_probe(kernel.dispatcher, *args)  # the signature numba infers
        d = kernel.dispatcher
        cc.export(kernel.__name__, d.overloads[d.signatures[-1]].signature)(kernel.py_func)
        types_of[kernel.__name__] = type_key(args)
    digest = source_digest()
    cc.compile()
    (so,) = [p for p in out_dir.glob(f"{AOT_MODULE}*.so")]
    key = {"sources": digest, "machine": platform.machine(), "file": so.name, "types": types_of}
    (out_dir / f"{AOT_MODULE}.json").write_text(json.dumps(key, indent=1))
    return so


if __name__ == "__main__":
    import time
    import warnings

    warnings.simplefilter("ignore")  # numba.pycc's pending deprecation
    t0 = time.perf_counter()
    try:
        path = build()
    except Exception as err:  # no compiler, no numba.pycc: the numba kernels still run
        print(
            f"kernels: not compiled ahead of time ({type(err).__name__}: {err}); "
            "sessions use numba",
            file=sys.stderr,
        )
        sys.exit(0)
    print(f"kernels: {path.name} compiled ahead of time in {time.perf_counter() - t0:.0f} s")
