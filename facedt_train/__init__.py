"""Training of the built-in SDM landmark model: not part of the installed tool.

Run from the repository root (the wheel does not ship this package)::

    python -m facedt_train.train --data ../shared/data/ict-facekit/ict_facekit.npz \
        --out facedt_usd/landmarks/models/sdm68.npz
    python -m facedt_train.train_regions --data ../shared/data/ict-facekit/ict_facekit.npz \
        --base facedt_usd/landmarks/models/sdm68.npz --out facedt_usd/landmarks/models/sdm68.npz

* :mod:`facedt_train.synth` - seeded training and held-out scenes: ICT-FaceKit heads rendered by
  :func:`facedt_usd.raster.render`;
* :mod:`facedt_train.parallel` - the forked worker pool both trainings share;
* :mod:`facedt_train.ridge` - validated ridge regression into
  :class:`~facedt_usd.landmarks.sdm.LinearStage`;
* :mod:`facedt_train.train` - the cascade (coarse and fine stages, face classifier);
* :mod:`facedt_train.train_regions` - the region stages on top of a trained cascade.

It uses only public names of :mod:`facedt_usd`; :mod:`facedt_usd` never imports it.
"""
