"""What `diffforce tune` writes into its folder for a deployed law (studies/tuning/loop.py's
_write), driven with a stand-in result: the tests of each deployed controller's export share it."""
import types


def write_tuned(scn, folder, gains: dict) -> set[str]:
    """Write a tune's files for `scn` tuned to `gains` into folder; the names written."""
    from diffforce.studies.tuning import loop

    class Folder:
        def write_json(self, name, doc):
            (folder / name).write_text("{}")

        def __truediv__(self, name):
            return folder / name

    result = types.SimpleNamespace(to_json=dict, to_yaml=lambda: "gains: {}\n", task=types.SimpleNamespace(base=scn),
                                   final=types.SimpleNamespace(gains=gains))
    loop._write(Folder(), result)
    return {p.name for p in folder.iterdir()}
