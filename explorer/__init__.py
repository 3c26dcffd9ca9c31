"""PreAfford Explorer: the viser web UI on top of the ``preafford`` library (UI only).

- :mod:`explorer.controller` - the shared world and every action on it (no viser).
- :mod:`explorer.app` - the viser scene and GUI that draw the controller and call it.
- :mod:`explorer.serve` - ``preafford explore``: load the model, build the app, serve.
- :mod:`explorer.bench` - ``preafford bench explore``: click and push latencies.
- :mod:`explorer.browser` - headless Chromium helpers for the browser tests.
"""
