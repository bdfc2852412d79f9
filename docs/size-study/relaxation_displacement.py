"""How far the relaxation moves the grains: each cached relaxed aggregate of N grains in a run
folder's aggregate cache against the same sphere aggregate rebuilt from its seed (the
construction is deterministic), both recentred at the centre of mass.

    python docs/size-study/relaxation_displacement.py RUNS/aggregates 1000 SEED [SEED ...]

prints, for each cache file that is one of the seeds' aggregates, the largest and the rms
displacement and the contacts at L < 2r as built and as relaxed."""
import glob
import sys

import numpy as np

from dustcollide.kernel.aggregate import attachment_distance, build_aggregate
from dustcollide.kernel.fragments import contact_pairs
from dustcollide.schemas.material import material_preset


def contacts(x, r):
    """Contacts at L < 2r, as the structure and the fragment count take them."""
    return len(contact_pairs(x, 2 * r))


def main(folder, n, seeds, filling_factor=0.24):
    m = material_preset("silica-0.76um")
    r = m.radius
    semi = (r * (n / filling_factor) ** (1 / 3),) * 3
    built = {}
    for s in seeds:
        b = build_aggregate(semi, n, r, attachment_distance(m), s)
        built[s] = b - b.mean(axis=0)
    for path in sorted(glob.glob(f"{folder}/aggregate-*.npz")):
        with np.load(path) as z:
            x = z["x"]
        if len(x) != n:
            continue
        for s, b in built.items():
            d = np.linalg.norm(x - b, axis=1)
            if d.max() < 0.1 * r:   # the same aggregate (another seed differs by grain radii)
                rg = np.sqrt((b ** 2).sum(axis=1).mean())
                print(f"{path.rsplit('/', 1)[-1][:26]} seed {s}: largest {d.max():.2e} m = {d.max() / rg:.1e} R_g,"
                      f" rms {np.sqrt((d ** 2).mean()):.1e} m; contacts built {contacts(b, r)}, relaxed {contacts(x, r)}")


if __name__ == "__main__":
    main(sys.argv[1], int(sys.argv[2]), [int(s) for s in sys.argv[3:]])
