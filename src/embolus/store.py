"""The checkpoint store of an ensemble or sweep: finished parts kept on disk as they finish.

A study writing ``out.nc`` keeps its parts in the folder ``out.nc.parts``: a manifest of
what is being computed (parameters, seed, version), one NetCDF file per finished part,
each written atomically, and a lock held while a process works on it. Running the same
command with ``--resume`` reads the finished parts and computes only the rest; the final
file is always assembled from the parts on disk, so a resumed study gives the same bytes
as one that was never stopped. The folder is removed once the final file is written.
"""

from __future__ import annotations

import fcntl
import json
import shutil
from pathlib import Path

import xarray as xr

from .results import atomic_path, check_output_path, write_netcdf
from .validation import InvalidValue


class Store:
    def __init__(self, output, manifest: dict, *, resume: bool):
        self.output = check_output_path(output, (".nc",))
        self.folder = Path(str(self.output) + ".parts")
        self.manifest = manifest
        self._lock = None
        if self.folder.exists() and not resume:
            raise InvalidValue(
                f"output = {str(output)!r}: {self.folder} holds an unfinished run; "
                "add --resume to finish it, or delete that folder to start again"
            )
        try:
            self.folder.mkdir(exist_ok=True)
            self._lock = open(self.folder / "lock", "a+")
        except OSError as exc:
            raise InvalidValue(f"output = {str(output)!r}: cannot write the store {self.folder} ({exc.strerror})") from None
        try:
            fcntl.flock(self._lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            self._lock.close()
            self._lock = None
            raise InvalidValue(f"output = {str(output)!r}: the store {self.folder} is locked by another running process") from None
        self._check_manifest()

    def _check_manifest(self) -> None:
        path = self.folder / "manifest.json"
        wanted = json.loads(json.dumps(self.manifest))
        if path.exists():
            found = json.loads(path.read_text())
            if found != wanted:
                keys = sorted(k for k in set(found) | set(wanted) if found.get(k) != wanted.get(k))
                details = "; ".join(f"{k}: stored {found.get(k)!r}, now {wanted.get(k)!r}" for k in keys)
                self.close()
                raise InvalidValue(f"--resume: {self.folder} was made by a different run ({details[:300]})")
        else:
            with atomic_path(path) as tmp:
                tmp.write_text(json.dumps(wanted, indent=1))

    def part_path(self, name: str) -> Path:
        return self.folder / f"{name}.nc"

    def done(self, name: str) -> bool:
        return self.part_path(name).exists()

    def save(self, name: str, ds: xr.Dataset) -> None:
        write_netcdf(ds, self.part_path(name))

    def load(self, name: str) -> xr.Dataset:
        with xr.open_dataset(self.part_path(name), engine="netcdf4") as ds:
            return ds.load()

    def finish(self, ds: xr.Dataset) -> Path:
        """Write the final file, then remove the parts."""
        write_netcdf(ds, self.output)
        self.close()
        shutil.rmtree(self.folder, ignore_errors=True)
        return self.output

    def close(self) -> None:
        if self._lock is not None:
            self._lock.close()
            self._lock = None

    def __del__(self):
        self.close()
