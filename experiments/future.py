"""The questions the paper leaves open (its last section; issue 24 item 6), each a study with its
own HDF5 files, figure and verdicts: ``python -m experiments future [--quick]``.

* :mod:`.sigma_star`: sigma* and large deformation (C engine; full scale ~10 min on 2 cores);
* :mod:`.threshold_disorder`: a random threshold per spring (C engine; ~15 min);
* :mod:`.energy_r`: the energy criterion's sigma_max against r, both readings (C engine; ~5 min);
* :mod:`.networks`: orientation and isotropy on spring networks (the pure-JAX engine: hours at
  full scale; run it by name, ``python -m experiments networks``, and ``future`` summarises it
  when its summary exists).

Writes DIR/<scale>/summary_future.json: every study's verdicts and wall time in one file
(docs/beyond.md reports them).
"""

from __future__ import annotations

import json
import time

from ._common import data_dir
from . import energy_r, sigma_star, threshold_disorder

STUDIES = {"sigma_star": sigma_star, "threshold_disorder": threshold_disorder, "energy_r": energy_r}


def run(scale, out, figdir=None, progress=True, **_):
    figs, summary = {}, {}
    for name, mod in STUDIES.items():
        t0 = time.perf_counter()
        f, s = mod.run(scale, out, figdir, progress=progress)
        figs.update(f)
        summary[name] = dict(verdicts=s["verdicts"], wall_seconds_of_runs=s["wall_seconds"],
                             seconds_this_call=time.perf_counter() - t0)
    networks = data_dir(out, scale) / "summary_networks.json"
    if networks.exists():
        s = json.loads(networks.read_text())
        summary["networks"] = dict(verdicts=s["verdicts"], wall_seconds_of_runs=sum(s["wall_seconds"].values()))
    (data_dir(out, scale) / "summary_future.json").write_text(json.dumps(summary, indent=1, default=str))
    return figs, summary
