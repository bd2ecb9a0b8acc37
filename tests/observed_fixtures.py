"""Small observed days for the service, e2e and browser tests: the real I-24 day
(``../shared/data/i24-westbound-2022-11-30``, 360 steps) truncated to a few steps with its calibrated
parameters (``examples/i24-2022-11-30-params.json``) cut to match, and the CSV example
``examples/observed-small``; as multipart parts or as a zip."""

from __future__ import annotations

import io
import json
import zipfile
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
I24 = REPO.parent / "shared" / "data" / "i24-westbound-2022-11-30"
I24_PARAMS = REPO / "examples" / "i24-2022-11-30-params.json"
SMALL = REPO / "examples" / "observed-small"
MATRICES = ("q_hat", "rho_hat", "v_hat")
VECTORS = ("lane_mapping", "on_ramp_mapping", "off_ramp_mapping")
#: a short day keeps an analysis at a few MPC windows (Nc = 5)
SHORT_DAY_STEPS = 40


def truncated_i24(dest: Path, steps: int = SHORT_DAY_STEPS, start: int = 0) -> tuple[Path, Path]:
    """Steps ``start .. start + steps - 1`` of the I-24 day as .npy files in ``dest/fields`` and the
    calibrated parameters with their ramp series cut to the same steps (``dest/params.json``)."""
    fields = dest / "fields"
    fields.mkdir(parents=True, exist_ok=True)
    for name in MATRICES:
        np.save(fields / f"{name}.npy", np.load(I24 / f"{name}.npy")[start:start + steps])
    for name in VECTORS:
        np.save(fields / f"{name}.npy", np.load(I24 / f"{name}.npy"))
    params = json.loads(I24_PARAMS.read_text())
    for ramp in params["on_ramps"]:
        if isinstance(ramp["inflow_veh_h"], list):  # T - 1 values, as the calibration writes them
            ramp["inflow_veh_h"] = ramp["inflow_veh_h"][start:start + steps - 1]
    for ramp in params["off_ramps"]:
        if isinstance(ramp["split_ratio"], list):
            ramp["split_ratio"] = ramp["split_ratio"][start:start + steps - 1]
    params["name"] = f"I-24 WB 2022-11-30, steps {start}-{start + steps - 1}"
    params.pop("fit", None)
    params.pop("source", None)
    out = dest / "params.json"
    out.write_text(json.dumps(params))
    return fields, out


def parts(directory: Path, field: str = "observed") -> list[tuple[str, tuple[str, bytes, str]]]:
    """Every file of ``directory`` as a multipart part (for httpx/TestClient ``files=``)."""
    return [(field, (p.name, p.read_bytes(), "application/octet-stream"))
            for p in sorted(directory.iterdir()) if p.is_file()]


def zip_bytes(directory: Path, folder: str = "", skip: tuple[str, ...] = ()) -> bytes:
    """The files of ``directory`` zipped (under ``folder/`` when given, as a zipped directory is)."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
        for p in sorted(directory.iterdir()):
            if p.is_file() and p.name not in skip:
                z.write(p, f"{folder}/{p.name}" if folder else p.name)
    return buf.getvalue()
