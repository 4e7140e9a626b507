import sys

try:
    from .cli import main
except KeyboardInterrupt:
    # Ctrl-C while the command is still importing: nothing was started or
    # written, so exit as an interrupted command does (cli.main: 130), quietly.
    sys.exit(130)

sys.exit(main())
