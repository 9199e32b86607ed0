"""``fieldray view``: explore a volume in the browser. The server renders
with the core and streams frames to a page (trame, trame-rca,
trame-vuetify); see :class:`~fieldray.viewer.app.Viewer`."""

from __future__ import annotations


def _in_notebook() -> bool:
    try:
        from IPython import get_ipython
    except ImportError:
        return False
    shell = get_ipython()
    return shell is not None and hasattr(shell, "kernel")


def view(volume, tf="bands", port: int = 0, open_browser: bool = True, inline=None,
         width: int = 1100, height: int = 700, **options):
    """Explore ``volume`` (a :class:`fieldray.Volume` or array) in the
    browser, served on 127.0.0.1 behind a random token.

    In a Jupyter notebook (``inline=None`` detects it) the server runs in a
    background thread and the page is shown inline (an ``IFrame`` of
    ``width`` × ``height``, returned); elsewhere this serves until
    interrupted, printing the URL. Returns the :class:`Viewer` otherwise
    (``inline=False`` in a notebook: started in the background, URL on
    ``viewer.url``).

    Under ``mpiexec -n N`` (every rank runs the script) every rank renders
    (sort-first, :mod:`fieldray.viewer.ranks`): rank 0 serves until
    interrupted (``inline`` does not apply) and returns the Viewer; the
    other ranks render its frames and return ``None`` once it stops."""
    from ..sortfirst.render import launched_ranks
    from ..volume import as_volume
    from .app import Viewer

    if launched_ranks() > 1:
        from . import ranks

        return ranks.view(volume, tf, port=port, open_browser=open_browser, **options)

    viewer = Viewer(as_volume(volume), tf, **options)
    notebook = _in_notebook() if inline is None else bool(inline)
    if notebook or inline is False and _in_notebook():
        url = viewer.start_in_background(port=port)
        if not notebook:
            return viewer
        from IPython.display import IFrame

        frame = IFrame(url, width=width, height=height)
        frame.viewer = viewer
        return frame
    viewer.serve(port=port, open_browser=open_browser)
    return viewer
