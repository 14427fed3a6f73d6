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


def differences(found: dict, wanted: dict) -> str:
    """The keys where two manifests differ, scenario parameters by name."""
    out = []
    for key in sorted(set(found) | set(wanted)):
        a, b = found.get(key), wanted.get(key)
        if a == b:
            continue
        if isinstance(a, dict) and isinstance(b, dict):
            out += [f"{key}.{k}: stored {a.get(k)!r}, now {b.get(k)!r}" for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)]
        else:
            out.append(f"{key}: stored {a!r}, now {b!r}")
    return "; ".join(out)


class Store:
    def __init__(self, output, manifest: dict, *, resume: bool):
        self.output = check_output_path(output, (".nc",))
        self.folder = Path(str(self.output) + ".parts")
        self.manifest = json.loads(json.dumps(manifest))
        self._lock = None
        self.finished = None
        if self.folder.exists() and not resume:
            raise InvalidValue(
                f"output = {str(output)!r}: {self.folder} holds an unfinished run; "
                "add --resume to finish it, or delete that folder to start again"
            )
        if resume and not self.folder.exists() and self.output.exists():
            self.finished = self._read_finished()
            return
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

    def _read_finished(self) -> xr.Dataset:
        """With --resume on a finished output: the output itself, if it was made by this very run."""
        try:
            with xr.open_dataset(self.output, engine="netcdf4") as ds:
                found = json.loads(ds.attrs.get("study", "{}"))
                if found == self.manifest:
                    return ds.load()
        except (OSError, ValueError):
            found = {}
        raise InvalidValue(f"--resume: {self.output} is finished, but by a different run "
                           f"({differences(found, self.manifest)[:400] or 'not an embolus study'})")

    def _check_manifest(self) -> None:
        path = self.folder / "manifest.json"
        if path.exists():
            found = json.loads(path.read_text())
            if found != self.manifest:
                self.close()
                raise InvalidValue(f"--resume: {self.folder} was made by a different run ({differences(found, self.manifest)[:400]})")
        else:
            with atomic_path(path) as tmp:
                tmp.write_text(json.dumps(self.manifest, indent=1))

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
        """Write the final file (which records the manifest), then remove the parts."""
        ds.attrs["study"] = json.dumps(self.manifest)
        write_netcdf(ds, self.output)
        self.close()
        shutil.rmtree(self.folder, ignore_errors=True)
        return self.output

    def close(self) -> None:
        if self._lock is not None:
            self._lock.close()
            self._lock = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __del__(self):
        self.close()
