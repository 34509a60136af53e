"""``gpubake serve``: an HTTP bake service with jobs persisted in SQLite.

* :mod:`.config` -- :class:`ServiceConfig` (limits, paths, token), the job options.
* :mod:`.db` -- the job store (SQLite, WAL).
* :mod:`.worker` -- bake worker processes (one GL context each) and their supervisor
  (per-job timeout, cancel, crash recovery).
* :mod:`.app` -- the FastAPI application and :func:`serve`.

Nothing here is imported by ``import gpubake.service`` itself, so worker
processes do not import FastAPI.
"""
