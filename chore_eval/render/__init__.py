"""Pictures and 3D files of reconstructions: overlays and side views (``pictures``, ray cast with
:mod:`chore_eval.geometry.raycast`), glTF scenes (``gltf``), one colour per method (``colors``) and
``chore-eval render`` (``views``); the differentiable soft silhouette renderer and its mask terms that
the fitter and the baseline share, and the object-mask overlap every run records (``silhouette``)."""
