"""``fieldray view``: explore a volume in the browser. The server renders
with the core and streams frames to a page (trame, trame-rca,
trame-vuetify); see :class:`~fieldray.viewer.app.Viewer`."""

from __future__ import annotations


def view(volume, tf="bands", port: int = 0, open_browser: bool = True, **options):
    """Serve ``volume`` (a :class:`fieldray.Volume` or array) until
    interrupted, on 127.0.0.1 behind a random token; prints the URL."""
    from ..volume import as_volume
    from .app import Viewer

    Viewer(as_volume(volume), tf, **options).serve(port=port, open_browser=open_browser)
