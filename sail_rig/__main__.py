from sail_rig.cli import main

raise SystemExit(main())
