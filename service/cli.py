"""``sncm-serve``: the flags mirror ``Settings`` (each also readable from ``SNCM_<NAME>``)."""

from __future__ import annotations

import argparse
import logging
import sys
import types
import typing
from pathlib import Path

from pydantic import SecretStr, ValidationError

from sncm.cli import ArgumentParser
from sncm.errors import SNCMError
from sncm.manifest import load_bundle_manifest
from sncm.service.settings import Settings


def _base_type(annotation):
    """``Path | None`` -> ``Path``; ``Literal[...]`` stays as is."""
    if isinstance(annotation, types.UnionType) or typing.get_origin(annotation) is typing.Union:
        args = [a for a in typing.get_args(annotation) if a is not type(None)]
        return args[0] if len(args) == 1 else str
    return annotation


def build_parser() -> argparse.ArgumentParser:
    p = ArgumentParser(
        prog="sncm-serve",
        description="Serve an sncm bundle over HTTP (/act, OIP v2, /metrics, /monitor, /dashboard). "
        "Every flag can also be set as the environment variable SNCM_<FLAG> (e.g. SNCM_PORT=9000); "
        "flags win over the environment.",
    )
    for name, field in Settings.model_fields.items():
        flag = "--" + name.replace("_", "-")
        kind = _base_type(field.annotation)
        env = f"SNCM_{name.upper()}"
        default = field.default.get_secret_value() if isinstance(field.default, SecretStr) else field.default
        help_text = f"{field.description} [env {env}]"
        if kind is bool:
            p.add_argument(
                flag,
                dest=name,
                action=argparse.BooleanOptionalAction,
                default=None,
                help=help_text + f" (default: {default})",
            )
            continue
        kwargs: dict = {"dest": name, "default": None, "help": help_text + f" (default: {default})"}
        if typing.get_origin(kind) is typing.Literal:
            kwargs["choices"] = list(typing.get_args(kind))
            if "true" in kwargs["choices"]:  # a bare flag (--int8) means true, as when it was a boolean
                kwargs.update(nargs="?", const="true")
        elif kind in (int, float, Path):
            kwargs["type"] = kind
        p.add_argument(flag, **kwargs)
    return p


def settings_from_args(argv: list[str] | None = None) -> Settings:
    """Environment first, then the flags given on the command line."""
    args = build_parser().parse_args(argv)
    overrides = {k: v for k, v in vars(args).items() if v is not None}
    return Settings(**overrides)


def main(argv: list[str] | None = None) -> int:
    try:
        settings = settings_from_args(argv)
    except ValidationError as exc:
        for e in exc.errors():
            print(
                f"sncm-serve: --{'-'.join(str(x) for x in e['loc']).replace('_', '-')}: {e['msg']}",
                file=sys.stderr,
            )
        return 2
    if settings.bundle is not None:
        try:  # fail fast on a directory that is not a bundle; hashes and graphs are checked at startup
            load_bundle_manifest(settings.bundle)
        except SNCMError as exc:
            print(f"sncm-serve: {exc}", file=sys.stderr)
            return 2
    import uvicorn

    from sncm.service.app import create_app

    logging.basicConfig(
        level=settings.log_level.upper(), format="%(asctime)s %(levelname)s %(name)s: %(message)s"
    )
    app = create_app(settings)
    uvicorn.run(app, host=settings.host, port=settings.port, **uvicorn_options(settings))
    return 0


def uvicorn_options(settings: Settings) -> dict:
    """uvicorn's share of the server limits (the rest are the app's: see service/README.md)."""
    from sncm.service.protocol import make_protocol

    return {
        "http": make_protocol(settings.header_timeout_s, settings.body_timeout_s, settings.max_header_bytes),
        "timeout_keep_alive": settings.keep_alive_s,
        "timeout_graceful_shutdown": settings.graceful_shutdown_s,
        "limit_concurrency": settings.max_connections,
        "log_level": settings.log_level,
        "access_log": settings.access_log,
        "server_header": False,
        "lifespan": "on",
    }


if __name__ == "__main__":
    raise SystemExit(main())
