from aerodisp.cli import main

raise SystemExit(main())
