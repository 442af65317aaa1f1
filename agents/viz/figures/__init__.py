"""Figure makers for `minifab figures`: each module defines `make(out_dir) -> list[Path]`."""
