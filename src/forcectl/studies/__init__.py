"""Many runs: the Dask engine, studies (grids and random draws over scenario keys), the gain map, and the
side-by-side comparison of controllers. Library code: nothing here parses arguments or prints."""
