// Small page helpers every panel uses: elements by id, error lines, CSS variables, and the
// modal confirmation.

export const $ = (id) => document.getElementById(id);

// Show `e`'s message in the error line `id`, or clear it (`e` null).
export function showError(id, e) {
  $(id).textContent = e ? (e.message || String(e)) : '';
}

// A CSS variable's value on the root (the canvas and plots follow light and dark mode).
export const css = (name) => getComputedStyle(document.documentElement).getPropertyValue(name).trim();

// A modal confirmation (a <dialog>, reachable by keyboard): resolves true on confirm.
export function confirmDialog(title, text, okLabel = 'Confirm') {
  const d = $('confirm-dialog');
  $('confirm-title').textContent = title;
  $('confirm-text').textContent = text;
  $('confirm-ok').textContent = okLabel;
  return new Promise((resolve) => {
    const done = (value) => { d.close(); $('confirm-ok').onclick = null; $('confirm-cancel').onclick = null; resolve(value); };
    $('confirm-ok').onclick = () => done(true);
    $('confirm-cancel').onclick = () => done(false);
    d.oncancel = (e) => { e.preventDefault(); done(false); };
    d.showModal();
    $('confirm-cancel').focus();
  });
}
