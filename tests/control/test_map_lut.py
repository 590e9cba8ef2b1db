"""MAP's lookup table from a real ForzaETH file: ``MAPParams.from_lut_file`` on the NUC2 car's
steering lookup table (tests/data/forzaeth, MIT), inverted and read back against the file's
own cells."""

from pathlib import Path

import numpy as np

import jax.numpy as jnp

from rrjax.control.map import MAPParams
from rrjax.dynamics.lut import read_lut

LUT = Path(__file__).resolve().parents[1] / "data" / "forzaeth" / "NUC2_pacejka_lookup_table.csv"


def test_forzaeth_lut_round_trips_through_maps_inverse():
    deltas, speeds, ay = read_lut(LUT)
    m = MAPParams.from_lut_file(LUT)
    assert m.lut.shape == (48, 24) and np.all(np.isfinite(np.asarray(m.lut)))
    assert float(m.lut_v_lo) == speeds[0] and float(m.lut_v_hi) == speeds[-1]
    assert abs(float(m.lut_a_max) - np.nanmax(ay)) < 1e-5
    err_d, err_a = [], []
    for j in range(0, len(speeds), 2):
        col = ay[:, j]
        for i in range(1, len(deltas), 2):
            # the rising part of the column (what MAP inverts), cells the generator solved
            if np.isfinite(col[:i + 1]).all() and np.all(np.diff(col[:i + 1]) > 0):
                got = float(m.steer(jnp.asarray(col[i]), jnp.asarray(speeds[j])))
                err_d.append(abs(got - deltas[i]))
                # the lateral acceleration the table gives at that angle (rising part)
                err_a.append(abs(np.interp(got, deltas[:i + 1], col[:i + 1]) - col[i])
                             if got <= deltas[i] else
                             abs(np.interp(got, deltas, np.nan_to_num(col, nan=col[i])) - col[i]))
                # the sign follows the demand
                assert float(m.steer(jnp.asarray(-col[i]), jnp.asarray(speeds[j]))) == -got
    err_d, err_a = np.array(err_d), np.array(err_a)
    assert err_d.size > 500
    # the 48 x 24 resampling of a 59 x 65 table: exact-ish in the middle, coarse near each
    # speed's peak, where the inverse is steep (measured: median 0.24 mrad, p95 8.9 mrad, the
    # worst cell 46 mrad but 0.35 m/s^2 = 4.3 % of the table's top in lateral acceleration)
    assert np.median(err_d) < 1e-3 and np.percentile(err_d, 95) < 0.015
    assert err_a.max() < 0.05 * np.nanmax(ay)
