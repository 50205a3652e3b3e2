from quadftc.cli import main

raise SystemExit(main())
