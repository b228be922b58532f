"""``scripts.check_determinism``'s ``--structure``: a bad field is refused before any episode runs."""

from __future__ import annotations

from scripts import check_determinism


def test_a_misspelt_structure_field_is_refused_naming_the_closest(capsys) -> None:
    assert check_determinism.main(["--structure", '{"gear_eror": false}']) == 2
    err = capsys.readouterr().err
    assert "'gear_eror'" in err and "gear_error" in err
