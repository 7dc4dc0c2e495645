"""Write the sparse block-model fixture (run once; the CSV files are committed).

A made-up MassFlow-style export (no mine data): 4 m parent blocks on a 6 x 4 plan
grid, levels at 402..430 m, written sparse (only blocks that exist):
- the surface: plan columns i >= 4 stop two levels lower (their top blocks absent);
- a hole below the surface: cell (0, 3, 2) absent (the scenario's absent_below rule);
- sub-blocks: cell (2, 1, 6) split into eight 2 m sub-blocks with their own grades
  (one with CU_PCT -99); cell (1, 2, 7) has only its lower half (a 4 x 4 x 2 m
  sub-block, the rest absent: air at the surface);
- missing assays: CU_PCT -99 in three whole blocks, AU_GT empty in two.
Columns: MassFlow's mine-block names plus XINC/YINC/ZINC block sizes (m).
"""

import itertools

H = 4.0
X0, Y0, Z0 = 1002.0, 2002.0, 402.0
NX, NY, NZ = 6, 4, 8
rows = []
block_id = 0


def add(x, y, z, dx, dy, dz, rock, cu, au):
    global block_id
    block_id += 1
    dens = 2.7 if rock == "ORE" else 2.4
    mean_dia = 0.5 if rock == "ORE" else 0.8
    rows.append(
        f"{x:g},{y:g},{z:g},{dx:g},{dy:g},{dz:g},1,{block_id},{dens:g},"
        f"{mean_dia:g},{rock},{cu},{au}"
    )


missing_cu = {(3, 0, 1), (4, 2, 3), (1, 1, 5)}
missing_au = {(0, 0, 0), (5, 3, 2)}
for i, j, k in itertools.product(range(NX), range(NY), range(NZ)):
    top = NZ - 1 if i < 4 else NZ - 3
    if k > top or (i, j, k) == (0, 3, 2):
        continue
    x, y, z = X0 + i * H, Y0 + j * H, Z0 + k * H
    rock = "ORE" if k < 5 else "CAP"
    cu = f"{0.5 + 0.1 * i + 0.05 * j - 0.02 * k:.3f}" if rock == "ORE" else "0.05"
    au = f"{0.2 + 0.01 * (i + j + k):.3f}"
    if (i, j, k) in missing_cu:
        cu = "-99"
    if (i, j, k) in missing_au:
        au = ""
    if (i, j, k) == (2, 1, 6):
        for n, (a, b, c) in enumerate(itertools.product((-1, 1), repeat=3)):
            sub_cu = "-99" if n == 3 else f"{0.02 * (n + 1):.2f}"
            sub_rock = "ORE" if n < 5 else "CAP"  # 5 ORE sub-blocks, 3 CAP
            add(x + a, y + b, z + c, 2, 2, 2, sub_rock, sub_cu, au)
        continue
    if (i, j, k) == (1, 2, 7):
        add(x, y, z - 1, 4, 4, 2, rock, cu, au)
        continue
    add(x, y, z, 4, 4, 4, rock, cu, au)

with open("sparse_blocks.csv", "w") as f:
    f.write(
        "Easting,Northing,Elevation,XINC,YINC,ZINC,CavePeriod,BlockID,SolidsDen,"
        "MeanDia,Rock,CU_PCT,AU_GT\n"
    )
    f.write("\n".join(rows) + "\n")
