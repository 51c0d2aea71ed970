"""A simulated coil session of 200 steps as a CSV, for the tests of the certificate budget."""

from __future__ import annotations

import pathlib

import numpy as np

from magcal_node.calibration.metrology.budget import coil_matrix

#: The sensor's offset in the session [T].
OFFSET = np.array([150e-9, -90e-9, 60e-9])


def coil_csv(tmp_path: pathlib.Path) -> str:
    """Write a coil session whose coil has the default simulated errors; return the path.

    200 steps of a 50 uT spiral over the sphere, 0.7 s apart; the coil's orthogonality and
    scale errors and a 3 nT coil offset, the sensor's :data:`OFFSET` and 0.05 nT of seeded
    noise (SI: tesla, seconds).
    """
    i = np.arange(200) + 0.5
    z = 1.0 - 2.0 * i / 200
    phi = np.pi * (1.0 + 5.0 ** 0.5) * i
    command = 50e-6 * np.stack([np.sqrt(1 - z * z) * np.cos(phi),
                                np.sqrt(1 - z * z) * np.sin(phi), z], axis=1)
    produced = (command @ coil_matrix(np.array([120e-6, -80e-6, 50e-6]),
                                      np.array([2e-4, -1e-4, 1.5e-4])).T
                + np.array([3e-9, -2e-9, 5e-9]))
    raw = produced + OFFSET + 0.05e-9 * np.random.default_rng(4).standard_normal(produced.shape)
    path = tmp_path / 'coil.csv'
    rows = np.column_stack([0.7 * np.arange(200), raw, command])
    np.savetxt(path, rows, delimiter=',', header='t,bx,by,bz,ref_x,ref_y,ref_z', comments='')
    return str(path)
