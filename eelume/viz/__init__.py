"""Visualisation: the meshcat viewer (:mod:`eelume.viz.viewer`: recorder, scene, live view,
replay), the local meshcat server (:mod:`eelume.viz.meshcat_server`) and the headless-browser
check (:mod:`eelume.viz.browser`).

The package itself exports nothing: the viewer needs the ``viz`` extra, so its names are
imported from :mod:`eelume.viz.viewer`, which says which extra is missing.
"""

__all__: list[str] = []
