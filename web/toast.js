// Toasts: a short note in the corner that goes by itself (a run's result when it ends), with a
// Close button; announced politely to screen readers.

import { $ } from './dom.js';

// Show `text` for `ms` (a `bad` one is marked red on its edge).
export function toast(text, { bad = false, ms = 10000 } = {}) {
  const box = $('toasts');
  const t = document.createElement('div');
  t.className = `toast${bad ? ' bad' : ''}`;
  const p = Object.assign(document.createElement('p'), { textContent: text });
  const close = Object.assign(document.createElement('button'), { type: 'button', className: 'small', textContent: 'Close' });
  close.setAttribute('aria-label', 'Close the note');
  close.addEventListener('click', () => t.remove());
  t.append(p, close);
  box.append(t);
  while (box.children.length > 2) box.firstElementChild.remove();
  setTimeout(() => t.remove(), ms);
  return t;
}
