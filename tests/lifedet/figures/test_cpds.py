"""The CPD figure of `lifedet model --plot-cpds` (its colours: test_colours.py)."""
from __future__ import annotations

from lifedet import figures as F


def test_cpd_plot_shows_mission_text_as_written(default_mission, tmp_path):
    """A `$` in a mission's text is text, not mathtext: `$x^{$` used to stop the plot with a
    matplotlib parse error (an internal error of `lifedet model --plot-cpds`)."""
    from lifedet import mission as M

    text = default_mission.text.replace('meaning = "pH"', 'meaning = "costs $x^{$ & <b>"', 1)
    assert text != default_mission.text
    F.plot_cpds(M.loads(text, source="<dollar>"), tmp_path / "cpds.svg")
    assert "costs $x^{$ &amp; &lt;b&gt;" in (tmp_path / "cpds.svg").read_text()
