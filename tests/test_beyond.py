"""``voxtrace beyond``: cells per variant at every width, resumed, and a report of them."""

import json

import pytest

from experiments.beyond import WIDTHS, BeyondScene, run_beyond

TINY = (BeyondScene("builtin:blob", 32, (32, 16), 2),)


@pytest.fixture(scope="module")
def beyond(tmp_path_factory):
    out = tmp_path_factory.mktemp("beyond")
    ran = run_beyond(out, sections=["lane_maps"], quiet=True, scene_list=TINY, structures=("bvh",),
                     rays_list=("primary", "ao"))
    return out, ran


def _cell(out, rays, lane_map):
    return json.loads(next(out.glob(f"cells/lane_maps/blob-bvh-{rays}-lane_map={lane_map}.json")).read_text())


def test_rows_and_morton_tiles_make_the_same_warps_from_w32_and_scanline_differs(beyond):
    out, (ran, skipped) = beyond
    assert (ran, skipped) == (2 * 4, 0)
    for rays in ("primary", "ao"):
        morton, rows8 = _cell(out, rays, "morton8"), _cell(out, rays, "rows8")
        assert [r["width"] for r in morton["rows"]] == list(WIDTHS)
        # 32 lanes are the same 8 x 4 pixels in either order of the 8 x 8 tile, 64 the whole tile.
        for w in (32, 64):
            a = next(r for r in morton["rows"] if r["width"] == w)
            b = next(r for r in rows8["rows"] if r["width"] == w)
            assert a["efficiency"] == b["efficiency"] and a["steps"] == b["steps"]
        # Every map traces the same rays; its work-items off the image (whole groups cover it) run entry and exit.
        pixels = TINY[0].image[0] * TINY[0].image[1]
        rows = [_cell(out, rays, m)["rows"][0] for m in ("morton8", "rows8", "wg16", "scanline")]
        assert len({r["events"] - 2 * (r["lanes"] - pixels) for r in rows}) == 1
        assert len({r["lanes"] for r in rows}) > 1


def test_a_second_run_skips_every_cell_and_the_report_has_a_table_and_figure(beyond):
    out, _ = beyond
    assert run_beyond(out, sections=["lane_maps"], quiet=True, scene_list=TINY, structures=("bvh",),
                      rays_list=("primary", "ao")) == (0, 8)
    text = (out / "REPORT.md").read_text()
    assert "## Warp shapes (lane maps)" in text and "![lane_maps](lane_maps.png)" in text
    assert (out / "lane_maps.png").stat().st_size > 0
    assert text.count("| blob | bvh |") == 8


def test_the_re_packing_section_compares_every_policy_with_none_on_the_same_events(tmp_path):
    from simt.repack import POLICIES

    assert run_beyond(tmp_path, sections=["repacking"], quiet=True, scene_list=TINY, structures=("octree",),
                      rays_list=("ao",)) == (1 + len(POLICIES), 0)
    cells = [json.loads(p.read_text()) for p in (tmp_path / "cells" / "repacking").glob("*.json")]
    none = next(c for c in cells if not c["variant"])
    for c in cells:
        assert [r["events"] for r in c["rows"]] == [r["events"] for r in none["rows"]]
        if c["variant"]:
            assert c["rows"][-1]["regroups"] > 0 and c["variant"]["repack"] == 8
    text = (tmp_path / "REPORT.md").read_text()
    assert "## Ray re-packing (pools of 8 warps)" in text and "near full utilisation" in text


def test_the_loop_section_simulates_every_variant_over_the_same_work_items(tmp_path):
    from traversal.cfg import LOOPS

    assert run_beyond(tmp_path, sections=["loops"], quiet=True, scene_list=TINY, structures=("bvh",),
                      rays_list=("ao",)) == (len(LOOPS), 0)
    cells = {c["variant"]["loop"]: c for c in (json.loads(p.read_text())
                                               for p in (tmp_path / "cells" / "loops").glob("*.json"))}
    assert set(cells) == set(LOOPS)
    for loop, c in cells.items():
        assert [r["width"] for r in c["rows"]] == list(WIDTHS)
        assert [r["lanes"] for r in c["rows"]] == [r["lanes"] for r in cells["if-if"]["rows"]]
        assert all(0 < r["efficiency"] <= 1 for r in c["rows"])
    text = (tmp_path / "REPORT.md").read_text()
    assert "## Traversal-loop variants" in text and text.count("| blob | bvh | ao |") == len(LOOPS)


def test_the_structures_section_runs_every_preset_at_its_widths_and_the_dag_keeps_the_octrees_efficiency(tmp_path):
    from experiments.beyond import PRESET_WIDTHS

    structures = ("octree", "svdag", "bvh8")
    assert run_beyond(tmp_path, sections=["structures"], quiet=True, scene_list=TINY, structures=structures,
                      rays_list=("ao",)) == (len(structures) * len(PRESET_WIDTHS), 0)
    cells = [json.loads(p.read_text()) for p in (tmp_path / "cells" / "structures").glob("*.json")]
    by = {(c["structure"], c["variant"]["preset"]): c for c in cells}
    for (structure, preset), c in by.items():
        assert [r["width"] for r in c["rows"]] == list(PRESET_WIDTHS[preset])
        for r in c["rows"]:
            assert r["nodes_per_ray"] > 1 and r["voxels_per_ray"] > 0 and r["bytes_per_ray"] > 0
            assert 0 < r["efficiency"] <= 1 and 0 <= r["l2_hit_rate"] <= 1
        # The DAG is the octree's kernel over merged nodes: the same steps, so the same efficiency, to the bit.
        if structure == "svdag":
            octree = by[("octree", preset)]
            assert [r["efficiency"] for r in c["rows"]] == [r["efficiency"] for r in octree["rows"]]
            assert [r["nodes_per_ray"] for r in c["rows"]] == [r["nodes_per_ray"] for r in octree["rows"]]
            assert c["tree_bytes"] < octree["tree_bytes"]
    assert by[("bvh8", "rx7900xtx")]["rows"][0]["weights"] == "gfx1100"
    text = (tmp_path / "REPORT.md").read_text()
    assert "## Structures on today's GPUs" in text and "![structures](structures.png)" in text
    assert (tmp_path / "structures.png").stat().st_size > 0
    # A table row per cell and width, and the findings name the largest DAG-octree gap: none.
    assert text.count("| blob | ao |") == sum(len(c["rows"]) for c in cells)
    assert "the largest efficiency difference over 3 cell pairs is 0 " in text and "should pick" in text
