from lab.trainer.main import main

raise SystemExit(main())
