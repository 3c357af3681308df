"""Split external20's object files into validation and test halves (RULE.md): names sorted,
shuffled with random.Random(20), the first half validation. Writes split.json and the two
folders of links (objects_val/, objects_test/) that `studio eval --objects DIR` reads."""
import json
import random
from pathlib import Path

R = Path(__file__).parent
names = sorted(p.stem for p in (R / "objects").glob("*.toml"))
random.Random(20).shuffle(names)
half = len(names) // 2
split = {"validation": sorted(names[:half]), "test": sorted(names[half:])}
for part, folder in (("validation", "objects_val"), ("test", "objects_test")):
    d = R / folder
    d.mkdir(exist_ok=True)
    for n in split[part]:
        link = d / f"{n}.toml"
        if not link.exists():
            link.symlink_to(Path("..") / "objects" / f"{n}.toml")
(R / "split.json").write_text(json.dumps(split, indent=1) + "\n")
print(json.dumps(split, indent=1))
