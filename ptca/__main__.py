from ptca.cli import main

raise SystemExit(main())
