"""``python -m service`` is the same as the ``roadfriction`` console script."""

try:  # a Ctrl-C while the package imports: exit 130 quietly, as main() does afterwards
    from service.cli import main
except KeyboardInterrupt:
    raise SystemExit(130) from None

raise SystemExit(main())
