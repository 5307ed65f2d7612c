"""Every figure renders from fresh solves into valid images of the expected size."""
import struct

import pytest

from riemannian_planner.figures import make_figures


def _png_size(path):
    with open(path, 'rb') as f:
        head = f.read(24)
    assert head[:8] == b'\x89PNG\r\n\x1a\n', path
    return struct.unpack('>II', head[16:24])


@pytest.mark.parametrize('name,size', [('two_link_gravity', (1650, 1045)),
                                       ('two_link_drag', (1430, 660)),
                                       ('ur5', (1760, 1210)),
                                       ('ur5_limits', (1760, 1100)),
                                       ('two_link_disc', (1430, 660)),
                                       ('ur5_box', (1320, 770)),
                                       ('plan_summary', (990, 990))])
def test_figure_renders(tmp_path, name, size):
    out = make_figures(str(tmp_path), samples=31, grid=15, which=[name])
    png = tmp_path / f'{name}.png'
    assert _png_size(png) == size
    if name != 'plan_summary':
        svg = (tmp_path / f'{name}.svg').read_text()
        assert svg.lstrip().startswith('<?xml') and '</svg>' in svg
    assert out.table and all(row[2] > 0 for row in out.table)
    captions = (tmp_path / 'captions.md').read_text()
    assert name in captions
    assert '| scenario |' in (tmp_path / 'table.md').read_text()
