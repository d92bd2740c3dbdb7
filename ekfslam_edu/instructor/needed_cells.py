"""Which of a notebook's code cells an exercise needs: a static analysis for the grading sandbox.

:func:`needed` keeps, from the exercise's cell (and the graded names) back, each cell that binds a name a kept
cell reads or may change an object such a name refers to, transitively. Kept cells run in order in one shell.

The analysis reads each cell as IPython runs it (``%magic`` and ``!shell`` lines translated by IPython's own
``TransformerManager``, as the worker's shell does) and is conservative. A cell is **always kept** when it
binds names that cannot be read off its text (``from m import *``, ``global``), reads or writes the namespace
as a whole (``globals()``, ``locals()``, ``vars()``, ``exec``, ``eval``, ``__main__``, frames), runs a magic or
a shell line (other than ``%matplotlib``, a no-op in the sandbox), does not parse, or touches state outside
its names: files, processes, the interpreter, global random or floating-point state (``os``, ``sys``,
``shutil``, ``subprocess``…, ``open`` for writing, ``savefig``, ``np.save``, ``np.random.seed``, ``np.seterr``…).
When such a cell also reads the namespace as a whole, every cell before it is kept as well.

A cell **may change** a name's object when it assigns or deletes an attribute or item of it, calls its
methods, passes it to a call or iterates over it (module and class names excepted); a change through another
name counts when that name is linked to a needed one (one cell reads the one and binds the other).

``python -m ekfslam_edu.instructor.explain_cells NOTEBOOK FUNCTION`` prints each cell's verdict and reason.
"""

from __future__ import annotations

import ast
import builtins
import symtable
from dataclasses import dataclass, field

try:
    from IPython.core.inputtransformer2 import TransformerManager
except ImportError:  # pragma: no cover - grading needs IPython; without it every cell is kept
    TransformerManager = None

#: names whose use reads (or writes) the whole namespace, not a name one can see
DYNAMIC = frozenset({"globals", "locals", "vars", "eval", "exec", "get_ipython", "dir", "__main__",
                     "__builtins__", "__dict__", "_getframe", "currentframe", "f_globals", "f_locals", "f_back",
                     "breakpoint"})
#: modules whose every use may change state outside the cell's names (files, processes, the interpreter)
SIDE_EFFECT_MODULES = frozenset({"os", "sys", "shutil", "subprocess", "ctypes", "signal", "resource", "socket",
                                 "threading", "multiprocessing", "concurrent", "atexit", "builtins", "importlib",
                                 "pickle", "shelve", "tempfile", "gc", "faulthandler", "sqlite3", "urllib",
                                 "requests", "http", "asyncio", "io", "warnings", "locale", "random", "IPython",
                                 "inspect", "runpy", "code", "pdb", "logging"})
#: calls that change state outside the cell's names, whatever they are called on
SIDE_EFFECT_CALLS = frozenset({"save", "savez", "savez_compressed", "savetxt", "tofile", "dump", "write",
                               "write_text", "write_bytes", "writelines", "to_csv", "to_json", "to_pickle",
                               "to_parquet", "to_excel", "savefig", "imwrite", "mkdir", "makedirs", "chdir",
                               "rename", "unlink", "rmdir", "rmtree", "symlink_to", "hardlink_to", "touch", "chmod",
                               "seed", "set_state", "seterr", "seterrcall", "set_printoptions", "setrecursionlimit",
                               "filterwarnings", "simplefilter", "resetwarnings", "register", "reload", "system",
                               "popen", "Popen", "kill", "fork", "setRNGSeed", "setNumThreads", "use",
                               "threadpool_limits", "exit", "quit", "input", "setattr", "delattr", "__import__"})
#: the constructors of ``np.random`` that draw nothing from (nor seed) the global generator
RNG_CONSTRUCTORS = frozenset({"default_rng", "Generator", "SeedSequence", "PCG64", "PCG64DXSM", "Philox", "SFC64",
                              "MT19937", "BitGenerator"})
#: builtins that neither change their arguments nor run code of them beyond ``__len__``-like protocol methods
PURE_BUILTINS = frozenset({"print", "len", "repr", "str", "int", "float", "bool", "complex", "abs", "round",
                           "isinstance", "issubclass", "type", "id", "hash", "callable", "format", "range",
                           "hasattr", "getattr", "divmod", "pow", "chr", "ord", "bin", "hex", "oct", "ascii"})
COMPREHENSIONS = ("listcomp", "setcomp", "dictcomp")
LOOSE = "<loose>"
MATPLOTLIB_MAGIC = "get_ipython().run_line_magic('matplotlib',"


@dataclass
class Cell:
    """What one cell may do to the namespace (names at module level)."""

    binds: set = field(default_factory=set)        # names it may (re)bind or delete
    reads: set = field(default_factory=set)        # names it may read while it runs
    changes: set = field(default_factory=set)      # names whose objects it may change while it runs
    deferred: dict = field(default_factory=dict)   # {name it binds: names read when that is called, later}
    deferred_changes: dict = field(default_factory=dict)   # {name it binds: names changed when it is called}
    imports: set = field(default_factory=set)      # names it binds by an import statement
    always: bool = False                           # kept whatever it binds
    reads_all: bool = False                        # reads the namespace as a whole: every earlier cell kept
    why: str = ""


def _root(node):
    """The name at the bottom of ``a.b[c].d``, or ``None``."""
    while isinstance(node, (ast.Attribute, ast.Subscript, ast.Starred)):
        node = node.value
    return node.id if isinstance(node, ast.Name) else None


class _Scopes:
    """Which names a nested scope (function, lambda, class body, comprehension) takes from the module,
    from the compiler's own symbol table: ``x`` in ``def f(): x.append(1)`` is the module's, in
    ``def f(x): x.append(1)`` it is not."""

    KINDS = {ast.Lambda: "lambda", ast.ListComp: "listcomp", ast.SetComp: "setcomp", ast.DictComp: "dictcomp",
             ast.GeneratorExp: "genexpr"}

    def __init__(self, table):
        self.stack = [[table]]

    def enter(self, node):
        name = self.KINDS.get(type(node), getattr(node, "name", None))
        found = [c for t in self.stack[-1] for c in t.get_children()
                 if c.get_name() == name and c.get_lineno() == getattr(node, "lineno", None)]
        self.stack.append(found)

    def leave(self):
        self.stack.pop()

    def module_name(self, name: str) -> bool:
        """Whether ``name`` here is the module's (when the scope cannot be told apart from another: yes)."""
        if len(self.stack) == 1:
            return True
        tables = self.stack[-1]
        if not tables:
            return True
        for t in tables:
            try:
                sym = t.lookup(name)
            except KeyError:
                return True
            if sym.is_global() or sym.is_declared_global():
                return True
        return False


class _Visitor(ast.NodeVisitor):
    """What a cell may change and whether it must be kept whatever it binds (the names it binds and reads
    come from :mod:`symtable`, in :func:`analyse`)."""

    DEFERRED = (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda, ast.GeneratorExp)

    def __init__(self, info: Cell, side_modules: set, scopes: _Scopes):
        self.info = info
        self.side_modules = side_modules           # names bound to a side-effect module (this cell or earlier)
        self.scopes = scopes
        self.deferred = 0                          # > 0 inside a body that runs when called, not now
        self.owner = None                          # the module-level name a deferred body belongs to

    def _always(self, why, reads_all=False):
        if not self.info.always:
            self.info.why = why
        self.info.always = True
        self.info.reads_all |= reads_all

    def _changes(self, node):
        root = _root(node)
        if root is not None and self.scopes.module_name(root):
            if self.deferred:
                self.info.deferred_changes.setdefault(self.owner, set()).add(root)
            else:
                self.info.changes.add(root)

    # ---- what may change an object
    def _target(self, t):
        if isinstance(t, (ast.Tuple, ast.List)):
            for elt in t.elts:
                self._target(elt)
        elif isinstance(t, ast.Starred):
            self._target(t.value)
        elif not isinstance(t, ast.Name):          # `a.b = …`, `a[i] = …`, `del a[i]`: a's object changes
            self._changes(t)
            self.visit(t)

    def visit_Assign(self, node):
        self.visit(node.value)
        for t in node.targets:
            self._target(t)

    def visit_AnnAssign(self, node):
        if node.value is not None:
            self.visit(node.value)
        self.visit(node.annotation)
        self._target(node.target)

    def visit_AugAssign(self, node):
        self.visit(node.value)
        self._changes(node.target)                 # `x += …` changes a list in place (and rebinds a number)
        self._target(node.target)

    def visit_Delete(self, node):
        for t in node.targets:
            self._target(t)

    def visit_For(self, node):
        self._changes(node.iter)                   # iterating may consume an iterator
        self.generic_visit(node)

    visit_AsyncFor = visit_For

    def visit_comprehension(self, node):
        self._changes(node.iter)
        self.generic_visit(node)

    def visit_With(self, node):
        for item in node.items:
            self._changes(item.context_expr)       # entering and leaving a context manager changes it
        self.generic_visit(node)

    visit_AsyncWith = visit_With

    def visit_Call(self, node):
        func = node.func
        root = _root(func)
        name = func.attr if isinstance(func, ast.Attribute) else func.id if isinstance(func, ast.Name) else None
        if name in SIDE_EFFECT_CALLS or (root is not None and root in self.side_modules):
            self._always(f"`{ast.unparse(func)[:40]}(…)` may change state outside the cell's names")
        if name == "open" and isinstance(func, ast.Name):
            mode = node.args[1] if len(node.args) > 1 else next((k.value for k in node.keywords if k.arg == "mode"), None)
            if mode is not None and not (isinstance(mode, ast.Constant) and isinstance(mode.value, str)
                                         and not set(mode.value) & set("wax+")):
                self._always("`open(…)` for writing")
        if (isinstance(func, ast.Attribute) and isinstance(func.value, ast.Attribute) and func.value.attr == "random"
                and func.attr not in RNG_CONSTRUCTORS):
            self._always(f"`{ast.unparse(func)[:40]}(…)` draws from (or seeds) the global generator")
        if isinstance(func, ast.Attribute):
            self._changes(func)                    # a method call may change its object (not for modules)
        if not (isinstance(func, ast.Name) and func.id in PURE_BUILTINS):
            for arg in [*node.args, *(k.value for k in node.keywords)]:
                self._changes(arg)                 # a callee may change what it is given
        self.generic_visit(node)

    # ---- imports, dynamic names
    def visit_Import(self, node):
        for a in node.names:
            name = a.asname or a.name.split(".")[0]
            self.info.imports.add(name)
            if a.name.split(".")[0] in SIDE_EFFECT_MODULES:
                self.side_modules.add(name)

    def visit_ImportFrom(self, node):
        module = (node.module or "").split(".")[0]
        for a in node.names:
            if a.name == "*":
                self._always("a star import binds names one cannot see")
                continue
            name = a.asname or a.name
            self.info.imports.add(name)
            if module in SIDE_EFFECT_MODULES or node.level:
                self.side_modules.add(name)

    def visit_Global(self, node):
        self._always("`global` binds module names from inside a function")

    def visit_Name(self, node):
        if node.id in DYNAMIC:
            self._always(f"`{node.id}` reaches the namespace as a whole", reads_all=True)

    def visit_Attribute(self, node):
        if node.attr in DYNAMIC:
            self._always(f"`.{node.attr}` reaches a namespace as a whole", reads_all=True)
        self.generic_visit(node)

    def visit_Constant(self, node):
        if node.value == "__main__":
            self._always("`__main__` is the namespace as a whole", reads_all=True)

    # ---- scopes
    def _scoped(self, node):
        for d in getattr(node, "decorator_list", []):
            self.visit(d)
        args = getattr(node, "args", None)
        if isinstance(args, ast.arguments):        # defaults are evaluated in the enclosing scope
            for d in [*args.defaults, *(d for d in args.kw_defaults if d is not None)]:
                self.visit(d)
        self.scopes.enter(node)
        deferred = isinstance(node, self.DEFERRED)
        owner = self.owner
        if len(self.scopes.stack) == 2:            # a module-level def or class owns what its bodies do
            self.owner = getattr(node, "name", LOOSE)
        self.deferred += deferred
        skip = {*map(id, getattr(node, "decorator_list", [])), id(args)}
        for child in ast.iter_child_nodes(node):
            if id(child) not in skip:
                self.visit(child)
        self.deferred -= deferred
        self.owner = owner
        self.scopes.leave()

    visit_FunctionDef = visit_AsyncFunctionDef = visit_ClassDef = visit_Lambda = _scoped
    visit_ListComp = visit_SetComp = visit_DictComp = visit_GeneratorExp = _scoped


def _source(src: str) -> str:
    return TransformerManager().transform_cell(src) if TransformerManager is not None else src


def _names(table, info: Cell, deferred: bool = False, owner=None) -> None:
    """The module names ``table`` (a cell's symbol table) binds and reads, its nested scopes included: read
    now (the module's code, class bodies, list/set/dict comprehensions) or when called (functions, lambdas,
    generator expressions), by the module-level def or class that holds them (:data:`LOOSE`: none)."""
    kind, name = table.get_type(), table.get_name()
    if owner is None and kind != "module":
        owner = name if kind == "class" or name not in COMPREHENSIONS + ("lambda", "genexpr") else LOOSE
    deferred = deferred or (kind == "function" and name not in COMPREHENSIONS)
    for sym in table.get_symbols():
        if kind == "module" or sym.is_global() or sym.is_declared_global():
            if sym.is_assigned() or sym.is_imported():
                info.binds.add(sym.get_name())     # nested: a walrus in a comprehension, a `global` name
            if sym.is_referenced():
                if deferred:
                    info.deferred.setdefault(owner, set()).add(sym.get_name())
                else:
                    info.reads.add(sym.get_name())
    for child in table.get_children():
        _names(child, info, deferred, owner)


def _settle(info: Cell) -> None:
    """A body no module-level name owns (a lambda, a generator) may run whenever anything the cell binds or
    changes is used: it is owned by each of them."""
    for table in (info.deferred, info.deferred_changes):
        loose = table.pop(LOOSE, set())
        if loose:
            for n in info.binds | info.changes:
                table.setdefault(n, set()).update(loose)


def analyse(src: str, side_modules: set | None = None) -> Cell:
    """What cell ``src`` may do. ``side_modules`` (names bound to ``os``, ``sys``… by earlier cells) is updated."""
    side_modules = set() if side_modules is None else side_modules
    info = Cell()
    try:
        if TransformerManager is None:
            raise SyntaxError("IPython is not available")
        tree = ast.parse(_source(src))
        tree.body = [stmt for stmt in tree.body             # `%matplotlib …`: a no-op in the sandbox's shell
                     if not (isinstance(stmt, ast.Expr) and ast.unparse(stmt).startswith(MATPLOTLIB_MAGIC))]
        code = ast.unparse(tree)
        table = symtable.symtable(code, "<cell>", "exec")
        tree = ast.parse(code)                              # line numbers as the symbol table counts them
        _names(table, info)
        _Visitor(info, side_modules, _Scopes(table)).visit(tree)
        _settle(info)
    except (SyntaxError, ValueError, RecursionError, MemoryError) as exc:
        info.always, info.reads_all, info.why = True, True, f"not analysed ({type(exc).__name__})"
    return info


def needed(cells: list[str], target: int, names=(), why: dict | None = None) -> list[int]:
    """Indices of ``cells[:target + 1]`` to run, in order, so that cell ``target`` and the names ``names``
    see what running every cell up to ``target`` gives (the conservative analysis of this module's doc).
    ``why``, when given, receives each kept cell's reason."""
    why = {} if why is None else why
    side_modules: set = set()
    infos = [analyse(src, side_modules) for src in cells[:target + 1]]
    imported = set().union(*(c.imports for c in infos))
    bound_otherwise = set().union(*(c.binds - c.imports for c in infos))
    # names only ever bound by imports (modules, classes, functions), and the builtins no cell rebinds
    modules = (imported - bound_otherwise) | (set(dir(builtins)) - set().union(*(c.binds for c in infos)))
    links: dict[str, set] = {}
    for c in infos:
        for a in c.binds - modules:
            for b in (c.reads | set().union(*c.deferred.values())) - modules:
                links.setdefault(a, set()).add(b)
                links.setdefault(b, set()).add(a)
    # what using a name may read and change when it is a function (a class, an object holding a lambda):
    # its bodies' names, and those of the functions they use, transitively; every cell's definition counts
    body_reads: dict[str, set] = {}
    body_changes: dict[str, set] = {}
    for c in infos:
        for n, names_read in c.deferred.items():
            if n not in modules:                          # `np.stack(… for …)` does not make np a function
                body_reads.setdefault(n, set()).update(names_read)
        for n, names_changed in c.deferred_changes.items():
            if n not in modules:
                body_changes.setdefault(n, set()).update(names_changed - modules)
    uses = {}
    for n in body_reads.keys() | body_changes.keys():
        uses[n] = _linked({n}, body_reads)

    def reads(names: set) -> set:
        return names.union(*(uses[n] for n in names if n in uses))

    def changes(names: set) -> set:
        return set().union(*(body_changes.get(m, ()) for n in names if n in uses for m in uses[n]))

    if infos[target].reads_all:
        return list(range(target + 1))
    kept, later = {target}, reads(set(names) | infos[target].reads)   # what the kept cells after k read
    for k in range(target - 1, -1, -1):                               # a cell matters only to those after it
        c = infos[k]
        may_change = (c.changes | changes(c.reads)) - modules
        reason = (c.always and c.why) or (c.binds & later and "binds " + ", ".join(sorted(c.binds & later)[:4])) or (
            may_change & _linked(later, links) and "may change " + ", ".join(sorted(may_change & _linked(later, links))[:4]))
        if reason:
            why[k] = reason
            if c.reads_all:
                return list(range(k + 1)) + sorted(kept)
            kept.add(k)
            later |= reads(c.reads)
    return sorted(kept)


def _linked(names: set, links: dict) -> set:
    """``names`` and every name linked to one of them, transitively (one object, several names)."""
    reach, todo = set(names), list(names)
    while todo:
        for b in links.get(todo.pop(), ()):
            if b not in reach:
                reach.add(b)
                todo.append(b)
    return reach
