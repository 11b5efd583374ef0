"""The packaged scenarios (installed as ``canarm.scenarios``): ``canarm run NAME`` finds them by name."""
