"""Fleet scale: positions and stable ids of maneuver events, and replaying a fleet's archive.

- :mod:`service.fleet.position`: a GNSS position track and the position at an instant.
- :mod:`service.fleet.event_id`: the stable id of a maneuver event (vehicle, log, start).
- :mod:`service.fleet.manifest`: a fleet's archive as a manifest (vehicle, log, config).
- :mod:`service.fleet.archive`: each vehicle's logs replayed in one task, vehicles in
  parallel on a local process pool or an existing Dask cluster.

The events of an archive replay go to a Parquet dataset (:mod:`service.io.events_parquet`).
"""
