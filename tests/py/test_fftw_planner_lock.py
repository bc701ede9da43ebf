"""Every FFTW planner call in slfm's C sources holds slfm_fftw_lock() (DEVELOPERS.md, recon/fft_util.h).

FFTW's planner is not thread-safe and fftwf_make_planner_thread_safe() has no effect with Debian's
fftw3f_omp, so concurrent planning corrupts the heap. A call is taken as locked when, in the file's text
before it, the last slfm_fftw_lock() comes after the last slfm_fftw_unlock() (a plain mutex: no nesting).
"""
import os
import re

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
DIRS = ("recon", "sim", "daemon", "drivers")
# Planner functions (plans made or destroyed); fftwf_execute* and fftwf_malloc/free are thread-safe.
CALL = re.compile(r"\bfftwf_(plan_\w+|destroy_plan|make_planner_thread_safe|cleanup\w*|plan_with_nthreads"
                  r"|import_wisdom\w*|forget_wisdom)\s*\(")
EXEMPT = {"fftwf_make_planner_thread_safe"}  # called once, inside slfm_fftw_init's pthread_once


def strip_comments(text):
    """Blanks C comments, string and character literals, keeping offsets (and line numbers) intact."""
    def blank(m):
        return re.sub(r"[^\n]", " ", m.group(0))
    return re.sub(r"""/\*.*?\*/|//[^\n]*|"(?:\\.|[^"\\\n])*"|'(?:\\.|[^'\\\n])+'""", blank, text, flags=re.S)


def unlocked_calls(text):
    code = strip_comments(text)
    bad = []
    for m in CALL.finditer(code):
        name = m.group(0).split("(")[0].strip()
        if name in EXEMPT:
            continue
        before = code[:m.start()]
        held = max(before.rfind("slfm_fftw_lock()"), before.rfind("slfm_fftw_assert_locked()"))
        if held <= before.rfind("slfm_fftw_unlock()"):
            bad.append((code.count("\n", 0, m.start()) + 1, name))
    return bad


def test_checker_sees_unlocked_calls():
    good = "slfm_fftw_lock();\np = fftwf_plan_dft_1d(n, a, a, 1, 0);\nq = fftwf_plan_dft_1d(n, b, b, 1, 0);\n" \
           "slfm_fftw_unlock();\nfftwf_execute(p);\n"
    assert unlocked_calls(good) == []
    bad = good + "/* slfm_fftw_lock(); */\nfftwf_destroy_plan(p);\n"
    assert unlocked_calls(bad) == [(7, "fftwf_destroy_plan")]
    helper = "static void drop(void)\n{\n    slfm_fftw_assert_locked();\n    fftwf_destroy_plan(p);\n}\n"
    assert unlocked_calls(good + helper) == []


def test_every_planner_call_holds_the_lock():
    seen, bad = 0, []
    for d in DIRS:
        for dirpath, _, files in os.walk(os.path.join(ROOT, d)):
            for f in files:
                if not f.endswith((".c", ".h")):
                    continue
                path = os.path.join(dirpath, f)
                with open(path, encoding="utf-8", errors="replace") as fh:
                    text = fh.read()
                seen += len(CALL.findall(strip_comments(text)))
                bad += [f"{os.path.relpath(path, ROOT)}:{line}: {name} without slfm_fftw_lock()"
                        for line, name in unlocked_calls(text)]
    assert seen > 0  # the PSF generator plans transforms
    assert not bad, "\n".join(bad)


def test_threads_initialised_only_in_fftw_setup():
    """fftwf_init_threads() changes FFTW's global planner: it must run once, before any plan, which only
    slfm_fftw_init's one-time setup guarantees (called late, beside another thread's planning, it crashed
    slfmd inside FFTW). So no other C source of slfm's may call it."""
    where = []
    for d in DIRS:
        for dirpath, _, files in os.walk(os.path.join(ROOT, d)):
            for f in files:
                if f.endswith((".c", ".h")):
                    path = os.path.join(dirpath, f)
                    code = strip_comments(open(path, encoding="utf-8", errors="replace").read())
                    if re.search(r"\bfftwf_init_threads\s*\(", code):
                        where.append(os.path.relpath(path, ROOT))
    assert where == ["recon/fft_util.c"], where
    code = strip_comments(open(os.path.join(ROOT, "recon", "fft_util.c")).read())
    setup = code[code.index("static void fftw_setup(void)"):]
    setup = setup[:setup.index("\n}\n")]
    assert "fftwf_init_threads()" in setup
