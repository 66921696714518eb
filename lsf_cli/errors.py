"""One-line errors for every `lsf` command: the problem and the fix, exit code 2.

Click's own usage errors (a missing argument, a bad option value, an unknown command or
option) print a four-line usage block; :class:`OneLineGroup` (the `lsf` group and its
subgroups) and :class:`OneLineErrors` (a command) turn every one of them into the one line
``Error: <problem> (usage: <command> <arguments>; <command> --help)``. ``lsf`` alone, or a group
without its command, still prints the help (that is no error message)."""

from __future__ import annotations

from typing import Any

import click
from click.exceptions import NoArgsIsHelpError


class UsageError(click.UsageError):
    """Bad input: one line naming the problem and the fix; exit code 2."""

    def show(self, file: object = None) -> None:
        click.echo(f"Error: {self.format_message()}", file=file, err=file is None)  # type: ignore


def one_line(e: click.UsageError) -> UsageError:
    """Click's usage error ``e`` as one line, with the command's usage as the fix."""
    if isinstance(e, UsageError):
        return e
    message = " ".join(e.format_message().split())
    ctx = e.ctx
    if ctx is not None:
        pieces = " ".join(ctx.command.collect_usage_pieces(ctx))
        message = (f"{message.rstrip('.')} (usage: {ctx.command_path} {pieces}; "
                   f"{ctx.command_path} --help)")
    return UsageError(message, ctx)


class _OneLineContext:
    """Makes the context of a click command or group, its usage errors as one line."""

    def make_context(self, *args: Any, **kwargs: Any) -> click.Context:
        try:
            return super().make_context(*args, **kwargs)  # type: ignore[misc]
        except NoArgsIsHelpError:
            raise
        except click.UsageError as e:
            raise one_line(e) from None


class OneLineErrors(_OneLineContext, click.Command):
    """A command whose bad input (click's own checks included) is one line on stderr, exit 2."""


class OneLineGroup(_OneLineContext, click.Group):
    """A group whose usage errors, and those of every command and group below it, are one
    line; its commands and subgroups are of these classes too."""

    command_class = OneLineErrors
    group_class = type  # subgroups: OneLineGroup

    def invoke(self, ctx: click.Context) -> Any:
        try:
            return super().invoke(ctx)
        except NoArgsIsHelpError:
            raise
        except click.UsageError as e:
            raise one_line(e) from None
