"""cu-infer's index operations, the implementation `cu detect` runs, for training to use.

``fps(xyz, m)``, ``ball_query(xyz, centres, radius, k)`` and ``three_nn(unknown, known)`` take
float32 points ``(N, 3)`` or batched ``(..., N, 3)`` (camera rect frame, metres);
``roi_pool(xyz, box, extra_width, num_points)`` and ``roi_pool_many(xyz, boxes, extra_width,
num_points)`` one cloud ``(N, 3)``. They return int64 indices (three-NN also float32 weights)
with the rules of ``models/src/cumodels/index_ops.py`` that the shared vectors
``models/testdata/index_ops.json`` pin, and run without the GIL. Bad input raises
``ValueError`` naming the argument.
"""

from ._native import ball_query, fps, roi_pool, roi_pool_many, three_nn

__all__ = ["fps", "ball_query", "three_nn", "roi_pool", "roi_pool_many"]
