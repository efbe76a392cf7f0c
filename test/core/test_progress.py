"""The long jobs' progress bar: whole, sparse lines on a log; in-place redraws on a terminal."""
import io

from ihoi_core.progress import progress_bar


class Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_a_log_gets_a_line_at_the_start_and_the_end_not_one_per_step():
    log = io.StringIO()
    bar = progress_bar(500, 'sample', initial=100, stream=log)
    for i in range(400):
        bar.set_postfix_str(f'object {i}', refresh=False)
        bar.update()
    bar.close()
    lines = log.getvalue().splitlines()
    assert '\r' not in log.getvalue()
    assert len(lines) == 2
    assert '100/500' in lines[0]
    assert '500/500' in lines[1] and 'sample/s' in lines[1] and 'object 399' in lines[1]


def test_a_terminal_line_is_redrawn_in_place():
    terminal = Terminal()
    bar = progress_bar(10, 'frame', stream=terminal)
    bar.update(10)
    bar.close()
    text = terminal.getvalue()
    assert text.startswith('\r') and text.endswith('\n')
    assert text.count('\n') == 1 and '10/10' in text


def test_a_disabled_bar_writes_nothing():
    log = io.StringIO()
    bar = progress_bar(10, stream=log, enabled=False)
    bar.update(10)
    bar.close()
    assert log.getvalue() == ''
