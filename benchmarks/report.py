"""Markdown tables of benchmark results, printed the same way by every benchmark."""


def print_table(title: str, header: list[str], rows: list[list[str]]) -> None:
    print(title)
    print("| " + " | ".join(header) + " |")
    print("|" + "---|" * len(header))
    for row in rows:
        print("| " + " | ".join(row) + " |")
