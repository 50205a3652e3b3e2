from sim_vehicle.cli import main

raise SystemExit(main())
