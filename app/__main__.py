from legcap.cli import main

raise SystemExit(main())
