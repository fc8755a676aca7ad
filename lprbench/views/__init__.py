"""Views: the images methods read, made from a Scan.

    from lprbench.views.range_image import RangeImageConfig, range_image, pad_wrap, preset
    image = range_image(scan, preset("helipr-ouster"))   # (126, 1022, 3) float32 in [0, 255]
    padded = pad_wrap(image, 28)                          # (126, 1078, 3), the network's input x 255
    from lprbench.views.bev import BEVConfig, bev_image
    bev = bev_image(scan, BEVConfig())                    # (201, 201) float32 in [0, 255]

Modules: range_image (ImLPR's range-image view, RIV), normal_ratio (its third channel), neighbourhoods (the
exact k-NN behind it, compiled by numba), normal_ratio_torch (the same channel in torch, for a GPU),
deferred_normals (the range image with that channel left to a torch device), resize (OpenCV's
INTER_AREA / INTER_LINEAR, as the released code), presets (one per dataset format, "released" or "lprbench"
values), bev (BEVPlace's bird's-eye view), yaw (the rotation of the yaw sweep, and range images of a scan at
several yaw angles with the exact normal ratio computed once).

Exact and approximate normal ratio (RangeImageConfig.normal_method). "exact" equals a per-point float64 SVD of
the k = 15 nearest neighbours: on the real OS2-128 scan every pixel within 3e-5 (0-255 scale) of the released
generator's output, which runs float32 SVDs. "approx" takes neighbours from a window of the range-image raster
(normal_window, rows x columns half-sizes, default (3, 1): 20 candidate pixels, the 15 nearest in 3-D kept;
one point per pixel; float32 moments) instead of a k-d tree. Measured on the real OS2-128 scan, the final
126 x 1022 normal channel against the exact one over pixels with a return (tests/benchmarks/
test_views_bench.py prints these):
    window (3, 1): mean |deviation| 10.95 on the 0-255 scale, median 4.54, p90 32.1, p99 59.4; 32 % within 1.0
    window (4, 2): mean 3.27, median 0.00, p90 9.95, p99 40.0; 66 % within 1.0 (about twice the time)
The reflectivity and range channels are unchanged. The deviation is largest where a point's nearest 3-D
neighbours lie outside the window (grazing ground, sparse far returns, depth edges). Use it for speed only,
never for results to be compared with ImLPR's.
"""
