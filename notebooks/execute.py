"""Executes notebooks headless with nbclient (used by notebooks/run).

    python notebooks/execute.py OUT_DIR NOTEBOOK.ipynb ...

Each notebook runs in a fresh kernel with the repository root as its working directory;
the executed copy (with outputs) goes to OUT_DIR, never over the tracked notebook. Exits 1
if any cell of any notebook fails (an assertion that a comparison failed included).
"""

import sys
import time
from pathlib import Path

import nbformat
from nbclient import NotebookClient
from nbclient.exceptions import CellExecutionError

ROOT = Path(__file__).resolve().parent.parent


def main(argv):
    out_dir = Path(argv[1])
    out_dir.mkdir(parents=True, exist_ok=True)
    failed = []
    for name in argv[2:]:
        path = Path(name)
        nb = nbformat.read(path, as_version=4)
        client = NotebookClient(nb, timeout=1200, kernel_name="python3",
                                resources={"metadata": {"path": str(ROOT)}})
        t = time.perf_counter()
        try:
            client.execute()
            status = "passed"
        except CellExecutionError as e:
            status = "FAILED"
            failed.append(path.name)
            # the cell's error, last lines (the assertion message)
            lines = [l for l in str(e).splitlines() if l.strip()]
            print("\n".join(lines[-6:]), file=sys.stderr)
        except Exception as e:  # kernel died, timeout
            status = "FAILED"
            failed.append(path.name)
            print(f"{path.name}: {type(e).__name__}: {e}", file=sys.stderr)
        finally:
            nbformat.write(nb, out_dir / path.name)
        print(f"notebook {path.name}: {status} in {time.perf_counter() - t:.1f} s "
              f"(executed copy: {out_dir / path.name})", flush=True)
    n = len(argv) - 2
    print(f"notebooks: {n - len(failed)} passed, {len(failed)} failed")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
