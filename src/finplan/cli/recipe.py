"""``finplan recipe check`` and ``finplan recipe schema``."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from ._apps import recipe_app
from ._common import Format, SetList, echo_json, is_stdout, set_option


@recipe_app.command("check")
def check(recipe: Path = typer.Argument(..., metavar="RECIPE", help="Recipe YAML file."),
          sets: SetList = set_option(),
          fmt: Format = typer.Option(Format.text, "--format", help="text (YAML) or json.")) -> None:
    """Validate a recipe and print what it resolved to (defaults filled in, paths absolute)."""
    from ..recipe import load_recipe

    r = load_recipe(recipe, sets)
    if fmt is Format.json:
        echo_json(r.to_dict())
    else:
        typer.echo(f"# {recipe}: valid (recipe schema {r.recipe})")
        typer.echo(r.to_yaml().rstrip())


@recipe_app.command("schema")
def schema(output: Optional[Path] = typer.Option(None, "--output", "-o", metavar="FILE",
                                                 help="Write the schema here; '-' is stdout (default: stdout).")
           ) -> None:
    """Print the recipe JSON Schema (point your editor's YAML plugin at it)."""
    from ..recipe import recipe_schema_json

    text = recipe_schema_json()
    if output is None or is_stdout(output):
        typer.echo(text)
        return
    from ..fileio import check_output_path, write_text_atomic

    check_output_path(output)
    write_text_atomic(output, text if text.endswith("\n") else text + "\n")
    typer.echo(f"wrote {output}", err=True)
