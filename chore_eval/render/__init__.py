"""Pictures and 3D files of reconstructions: the toolkit's ray caster (``raycast``), overlays and side
views (``pictures``), glTF scenes (``gltf``), one colour per method (``colors``) and ``chore-eval
render`` (``views``)."""
