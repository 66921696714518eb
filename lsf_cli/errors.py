"""One-line errors for every `lsf` command: the problem and the fix, exit code 2."""

from __future__ import annotations

import click


class UsageError(click.UsageError):
    """Bad input: one line naming the problem and the fix; exit code 2."""

    def show(self, file: object = None) -> None:
        click.echo(f"Error: {self.format_message()}", file=file, err=file is None)  # type: ignore


class OneLineErrors(click.Command):
    """A command whose bad input (click's own checks included) is one line on stderr, exit 2."""

    def make_context(self, *args: object, **kwargs: object) -> click.Context:
        try:
            return super().make_context(*args, **kwargs)  # type: ignore[arg-type]
        except click.UsageError as e:
            if isinstance(e, UsageError):
                raise
            raise UsageError(" ".join(e.format_message().split()), e.ctx) from None
